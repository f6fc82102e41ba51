"""What a sample bag holds: the live node's input topics (relative names, message types) under
the keys the observation builder uses, and the files beside the rosbag2 (``physgen data
to-bag`` writes them; replay and the demo read them for ``camera_T_root`` and metrics).
"""

TOPICS = {
    "image": ("camera/image", "sensor_msgs/msg/Image"),
    "camera_info": ("camera/camera_info", "sensor_msgs/msg/CameraInfo"),
    "hand_mask": ("masks/hand", "sensor_msgs/msg/Image"),
    "object_mask": ("masks/object", "sensor_msgs/msg/Image"),
    "joint_states": ("joint_states", "sensor_msgs/msg/JointState"),
    "tactile": ("tactile", "sensor_msgs/msg/PointCloud2"),
    # camera optical frame → hand root of each frame (the node's optional pose input); bags
    # made before it have none, and replay then takes ground_truth.json's pose
    "camera_T_root": ("camera_T_root", "geometry_msgs/msg/TransformStamped"),
}
GROUND_TRUTH_FILE = "ground_truth.json"
OBJECT_MESH_FILE = "object.ply"
