"""The hand: its description file, the URDF model with batched differentiable forward
kinematics (``model.HandModel``), the posed hand SDF composed from per-link volumes (``sdf``),
and the camera → hand-root mounts (``mount``: fixed extrinsic or FK over a full-body URDF).

Frames: ``camera_T_root`` places the URDF root link in the camera optical frame; every link
transform is ``camera_T_link`` [m]. May import ``geometry`` and ``physgen_ros.resources``;
nothing else of physgen_ros. Import from the submodules.
"""
