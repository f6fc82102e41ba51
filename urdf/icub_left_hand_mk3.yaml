# iCub mk3 left hand (icub-models: robots/left_hand_mk3/model.urdf, 11 actuated joints).
# Loaded by physgen_ros.hand.model.HandModel.from_description("icub_left_hand_mk3"); unknown keys
# are rejected. Lengths in metres, angles in radians.
name: icub_left_hand_mk3
urdf: icub:left_hand_mk3          # icub:<robot>, package://..., or a path relative to this file
root_link: l_hand_palm_link       # must be the URDF root
# The mk3 hand has four fingers: thumb, index, middle ("medium") and a pinky that drives the
# ring finger with it (no separate ring link in the model).
fingertip_links:
  - l_hand_thumb_fingertip_link
  - l_hand_index_fingertip_link
  - l_hand_medium_fingertip_link
  - l_hand_pinky_fingertip_link
# The tip of each distal phalanx in its link frame: the visual-mesh vertex farthest from the
# link origin (the distal joint), rounded to 0.1 mm.
fingertip_points:
  l_hand_thumb_fingertip_link: [0.0261, -0.0023, -0.0077]
  l_hand_index_fingertip_link: [0.0362, -0.0009, -0.0065]
  l_hand_medium_fingertip_link: [0.0362, -0.0009, -0.0065]
  l_hand_pinky_fingertip_link: [0.0362, -0.0009, -0.0065]
# Palm surface normal in l_hand_palm_link, out of the palm: the fingers extend along +x and
# close towards -z (fingertips move by about -0.065 m in z at half flexion); the palm mesh's
# inner face is its z-minimum at -0.003 m.
palm_normal: [0.0, 0.0, -1.0]
joint_limit_tolerance: 0.05       # encoder readings this far past a limit are clamped
sdf_pad_m: 0.006                  # per-link SDF volumes: box padding ...
sdf_voxel_m: 0.0016               # ... and voxel edge
sensors: icub_left_hand_mk3_sensors.yaml
# Default camera -> hand-root mount for demos and benchmarks: the palm root 0.35 m in front of
# the camera, fingers pointing right (+x), palm facing the camera (palm normal -z_root -> -z
# camera). A robot replaces this with a calibrated fixed extrinsic or a kinematic mount, e.g.
#   mount: {urdf: "icub:iCubGazeboV2_7", camera_link: head, hand_link: l_hand,
#           camera_link_T_optical: {rpy: [0, 0, 3.141592653589793]},
#           hand_link_T_root: {xyz: [0, 0, 0], rpy: [0, 0, 0]},
#           calibration: {xyz: [0, 0, 0], rpy: [0, 0, 0]}}
mount:
  camera_T_root: {xyz: [0.0, 0.0, 0.35], rpy: [0.0, 0.0, 0.0]}
  calibration: {xyz: [0.0, 0.0, 0.0], rpy: [0.0, 0.0, 0.0]}
