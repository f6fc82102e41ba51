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
    camera_T_root_source: mount # mount: the extrinsic above / the hand's (kinematic) mount;
                                # topic: subscribe camera_T_root (TransformStamped, camera → root)
    pose_max_age: 0.1           # [s] camera_T_root at most this much older than the image (topic)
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
    max_input_age: 1.0          # [s] on the node's clock: a newest image group older than this
                                # (a camera that fell silent) fails the request; 0: no bound
    # Frames of one grasp (the object rigid in the hand): earlier image groups are kept and the
    # ones of the newest frame's grasp, from other viewpoints, are fused into its reconstruction.
    fusion_max_frames: 3        # frames fused, the newest included; 1: single view
    fusion_history_frames: 8    # earlier groups kept ...
    fusion_history_spacing: 0.5 # [s] ... at least this far apart (stamps): 4 s of motion
    fusion_max_frame_age: 5.0   # [s] a kept frame older than the newest by more is not fused
    fusion_min_view_angle_deg: 15.0 # a frame whose viewpoint is within this of a fused one adds nothing
    fusion_joint_tolerance: 0.05 # [rad] finger motion beyond this starts a new grasp
    fusion_contact_tolerance: 0.005 # [m] contact motion (in the hand) beyond this does too
    fusion_carve_margin_voxels: 1.0 # the fused shape is cut to the views' hull grown by this; < 0: no cut
    fusion_fill_min_views: 2    # where this many frames' object pixels are left uncovered by the
                                # cut shape on crossing rays, the hull there is added; 0: no fill
    fusion_align_max_shift: 0.015 # [m] each frame's camera_T_root corrected across the line of
                                # sight against its hand mask, at most this far; 0: no correction
    fusion_model_evidence: ""   # what the model reads: fused (every frame's masks) or reference
                                # (the newest frame's; the others carve); empty: the model's own
