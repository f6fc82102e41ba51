"""Loading URDFs with their meshes, and the posed visual mesh of a robot as one trimesh.

This is the slow, exact reference path (a full mesh at a joint configuration). The live path
uses ``hand.model.HandModel``'s precomputed per-link SDFs instead.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import trimesh
import yourdfpy

from physgen_ros.resources import resolve_package_uri


def load_urdf(path: str | Path) -> yourdfpy.URDF:
    """Load a URDF and its visual meshes; ``package://`` URIs resolve through installed packages."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"URDF not found: {path}")
    base = path.parent
    return yourdfpy.URDF.load(
        str(path),
        filename_handler=lambda fname: str(resolve_package_uri(fname, base)),
        load_collision_meshes=False,
    )


def posed_mesh(
    urdf: yourdfpy.URDF, joint_positions: Mapping[str, float] | None = None
) -> trimesh.Trimesh:
    """All visual geometry of ``urdf`` at ``joint_positions`` [rad], merged, in the root frame [m].

    Joints left out keep their current value (zero after loading). Unknown joint names and
    non-finite angles raise ``ValueError``.
    """
    if joint_positions:
        unknown = sorted(set(joint_positions) - set(urdf.actuated_joint_names))
        if unknown:
            raise ValueError(f"unknown joint names: {unknown}")
        values = np.array(list(joint_positions.values()), dtype=np.float64)
        if not np.isfinite(values).all():
            raise ValueError("joint positions contain NaN or infinite values")
        urdf.update_cfg(dict(joint_positions))
    mesh = urdf.scene.to_mesh()
    if len(mesh.faces) == 0:
        raise ValueError("the URDF has no visual geometry")
    return mesh
