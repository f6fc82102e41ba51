"""Replay: recorded rosbag2 bags through the live node's own path, in-process (``bag_replay``,
``physgen replay BAG --out``) or republished over DDS for a running node (``live``); reading
cut or damaged bags (``bag_source``, ``bag_recovery``, ``bag_recovery_sqlite``); the outputs
written per frame (``preview``) and the demo on the bundled sample bags (``demo``). What a
sample bag holds: ``msg_adapters.bag_layout``.

May import ``inference`` and everything it may import, ``msg_adapters`` and ``eval`` (the
metrics against a bag's ground truth); not ``data``, ``train`` or ``bench``, and nothing on the
live path imports it. Import from the submodules.
"""
