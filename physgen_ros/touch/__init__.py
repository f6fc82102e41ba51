"""Touch: XELA uSkin decoding (CAN frames → baselines → contacts; ``xela``, and XELA's own
ROS 2 server messages in ``xela_server``), the CAN bus source (``bus``), the hand's sensor file
and its generator (``sensor_file``, ``sensor_layout``), and taxel contacts → camera-frame
contact points → the touch tensor [C, D] (``contacts``).

May import ``geometry``, ``hand`` and ``physgen_ros.resources``; nothing else of physgen_ros.
Import from the submodules.
"""
