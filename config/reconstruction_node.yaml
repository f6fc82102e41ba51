# Parameters of reconstruction_node (defaults; see physgen_ros/nodes/reconstruction_node.py).
# ros2 run physgen_ros reconstruction_node --ros-args --params-file config/reconstruction_node.yaml
# Input QoS defaults to sensor data (best effort, keep last 10, volatile), per input overridable
# with rclpy's read-only qos_overrides parameters (declared on activate; the topic is the
# resolved name, so under a namespace it starts with it), e.g. for a reliable camera driver:
#   /**:
#     ros__parameters:
#       qos_overrides:
#         /camera/image:
#           subscription:
#             reliability: reliable   # best_effort | reliable
#             history: keep_last      # keep_last | keep_all
#             depth: 10
# or on the command line: -p qos_overrides./camera/image.subscription.reliability:=reliable
/**:
  ros__parameters:
    checkpoint: ""              # Stage A folder (stage_a.json, vae/, flow/); empty: shipped model
    autostart: true             # configure + activate on start (false: drive the lifecycle)
    use_hand_mask: true         # subscribe masks/hand; false: render the hand mask from FK
    use_tactile: true           # subscribe tactile; false: touch-free reconstructions
    camera_T_root_xyz: [0.0]    # [m] fixed camera → hand-root extrinsic; [0.0]: the hand's mount
    camera_T_root_rpy: [0.0, 0.0, 0.0]
    sync_slop: 0.05             # [s] image / masks / camera_info stamps
    joint_max_age: 0.2          # [s] joint_states at most this much older than the image
    tactile_max_age: 0.2        # [s] tactile likewise
    steps: 0                    # Euler steps; 0: the checkpoint's default (stage_a.json)
    k: 1                        # best of K seeds
    seed: 42
    guidance: true              # physics guidance during sampling
    precision: ""               # auto / fp32 / bf16; "": the checkpoint's (auto: measured per CPU)
    continuous: false           # reconstruct continuously ...
    max_rate: 0.5               # [Hz] ... at most this often
    input_poll_rate: 20.0       # [Hz] inputs are taken in batches this often (a thread's wake)
