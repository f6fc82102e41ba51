"""Thin rclpy shells around the ROS-free core: the only part of physgen_ros that imports rclpy.

``reconstruction_node`` (the lifecycle node; its parameters in ``parameters``, its input
polling in ``input_polling``, its ``/diagnostics`` status in ``status``, publishers it cannot
hear in ``unheard``, reconstructions on the main thread in ``main_thread_jobs``) and
``xela_can_bridge``. May import ``inference`` and what it may import, and ``msg_adapters``;
never the offline world (``data``, ``train``, ``eval``, ``bench``) nor ``replay``.
"""
