"""physgen_ros: physically grounded reconstruction of hand-held objects.

The package root is ROS-free (numpy/torch); only ``physgen_ros.nodes`` imports rclpy. Layers,
each importing only those before it: ``geometry``, ``hand``, ``touch``, ``models`` →
``inference`` → ``nodes``, ``replay``; the offline world (``data``, ``train``, ``eval``,
``bench``) and ``cli`` may import them all, nothing on the live path imports it (README
"Layout"; ``test/test_layering.py``).
"""

__version__ = "0.1.0"
