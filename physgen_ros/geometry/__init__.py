"""Geometry: the camera-aligned grid and where it is placed, rigid transforms, the pinhole
camera, mesh → SDF (and the per-mesh SDF volumes posed SDFs are resampled from), URDF meshes,
the ray-cast renderer, and the lifted mask evidence (voxel → pixel lookups).

Numbers in, numbers out, in the conventions of ``grid``: metres in the camera optical frame,
grids ``[z, y, x]``, SDFs negative inside in normalised grid units. May import numpy, torch,
trimesh and the like, and ``physgen_ros.resources``; nothing else of physgen_ros. Import from
the submodules.
"""
