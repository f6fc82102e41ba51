"""Hand description files (``urdf/<hand>.yaml``): which URDF, root and fingertip links,
fingertip points, palm normal, joint-limit slack, per-link SDF settings, sensor file and
default mount. Loading one checks its keys and shapes; a
:class:`~physgen_ros.hand.model.HandModel` is built from it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from physgen_ros.geometry.link_sdf import DEFAULT_PAD_M, DEFAULT_VOXEL_M
from physgen_ros.hand.mount import HandMount, mount_from_dict
from physgen_ros.resources import icub_model_file, resolve_package_uri, urdf_dir


@dataclass(frozen=True)
class HandDescription:
    """A hand description file (``urdf/<hand>.yaml``); see ``urdf/icub_left_hand_mk3.yaml``.

    Parameters
    ----------
    name : str
        Hand name.
    urdf : str
        ``icub:<robot>`` (an ``icub-models`` robot), ``package://...``, or a path (relative to
        the description file's folder).
    root_link : str
        Must be the URDF's root link; checked on load.
    fingertip_links : tuple of str
        Links carrying the fingertips (and their tactile sensors).
    fingertip_points : tuple of (3,) tuples
        Fingertip point of each of those links, in the link frame [m].
    palm_normal : (3,) tuple
        Unit normal of the palm surface in the root frame, pointing out of the palm (the side the
        fingers close towards).
    joint_limit_tolerance : float
        [rad] slack beyond the URDF limits that is clamped rather than rejected.
    sdf_pad_m, sdf_voxel_m : float
        Padding and voxel size [m] of the per-link SDF volumes
        (``geometry.link_sdf.build_link_sdf``).
    sensors : str or None
        The hand's sensor file in ``urdf/`` (taxel layout), if any.
    mount : dict or None
        Default camera → root mount (``hand.mount.mount_from_dict``), if any.
    """

    name: str
    urdf: str
    root_link: str
    fingertip_links: tuple[str, ...]
    fingertip_points: tuple[tuple[float, float, float], ...]
    palm_normal: tuple[float, float, float]
    joint_limit_tolerance: float = 0.05
    sdf_pad_m: float = DEFAULT_PAD_M
    sdf_voxel_m: float = DEFAULT_VOXEL_M
    sensors: str | None = None
    mount: Mapping[str, Any] | None = None
    base_dir: str = "."

    @classmethod
    def load(cls, name_or_path: str | Path) -> HandDescription:
        """Read ``urdf/<name>.yaml`` of this package, or a YAML path; unknown keys rejected."""
        path = Path(name_or_path)
        if not path.suffix:
            path = urdf_dir() / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ValueError(f"hand description not found: {path}")
        data = yaml.safe_load(path.read_text())
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a hand description must be a YAML mapping")
        known = set(cls.__dataclass_fields__) - {"base_dir"}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"{path}: unknown hand description keys {sorted(unknown)}")
        required = {"name", "urdf", "root_link", "fingertip_links", "fingertip_points",
                    "palm_normal"}
        missing = required - set(data)
        if missing:
            raise ValueError(f"{path}: missing hand description keys {sorted(missing)}")
        links = tuple(str(x) for x in data["fingertip_links"])
        points = data["fingertip_points"]
        if not isinstance(points, Mapping) or set(points) != set(links):
            raise ValueError(f"{path}: fingertip_points must map exactly the fingertip_links")
        normal = np.asarray(data["palm_normal"], dtype=np.float64)
        if normal.shape != (3,) or not np.isfinite(normal).all() or np.linalg.norm(normal) < 1e-9:
            raise ValueError(f"{path}: palm_normal must be a non-zero 3-vector")
        return cls(
            name=str(data["name"]), urdf=str(data["urdf"]), root_link=str(data["root_link"]),
            fingertip_links=links,
            fingertip_points=tuple(tuple(float(c) for c in points[k]) for k in links),
            palm_normal=tuple(float(c) for c in normal / np.linalg.norm(normal)),
            joint_limit_tolerance=float(data.get("joint_limit_tolerance", 0.05)),
            sdf_pad_m=float(data.get("sdf_pad_m", DEFAULT_PAD_M)),
            sdf_voxel_m=float(data.get("sdf_voxel_m", DEFAULT_VOXEL_M)),
            sensors=data.get("sensors"), mount=data.get("mount"), base_dir=str(path.parent),
        )

    def sensors_path(self) -> Path | None:
        """The sensor file (relative paths resolve against the description's folder)."""
        return None if self.sensors is None else Path(self.base_dir) / self.sensors

    def default_mount(self) -> HandMount | None:
        """The description's ``mount`` section as a mount object (None when absent)."""
        return None if self.mount is None else mount_from_dict(self.mount)

    def urdf_path(self) -> Path:
        """The URDF file this description points to."""
        if self.urdf.startswith("icub:"):
            return icub_model_file(self.urdf[len("icub:"):])
        return resolve_package_uri(self.urdf, self.base_dir)
