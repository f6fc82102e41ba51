"""Pure functions between ROS 2 messages and physgen_ros's numpy types.

They accept rclpy messages and rosbags-deserialised messages alike (same field names).
``bag_layout`` states what a sample bag holds (the node's input topics and types, the
ground-truth files beside it), for the bag writer (``physgen data to-bag``) and replay alike.
"""
