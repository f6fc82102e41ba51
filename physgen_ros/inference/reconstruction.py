"""The result of a reconstruction and its pose convention.

Pose convention: ``position`` is the centroid of the reconstructed solid (camera frame, m);
``rotation`` has the principal axes of the solid as columns, ordered by decreasing extent,
the first two oriented towards +x and +y of the camera, the third their cross product (a
right-handed frame). Quaternions are (x, y, z, w).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from physgen_ros.geometry.grid import GridPlacement

# the version of a model that no shipped folder names (tests' small models, folders shipped
# before versions were recorded)
UNVERSIONED = "unversioned"


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """The result, in metres in the camera frame (see the module docstring for the pose)."""

    vertices: np.ndarray
    faces: np.ndarray
    sdf: np.ndarray
    placement: GridPlacement
    position: np.ndarray
    rotation: np.ndarray
    extents: np.ndarray
    interpenetration_cm3: float
    contact_residual_mm: float | None
    energies: list[float]
    best: int
    seed: int
    used_touch: bool
    timings_ms: dict[str, float]
    stamp_ns: int
    frame_id: str
    hand_sdf: np.ndarray
    contact_points: np.ndarray
    camera_T_root: np.ndarray | None = None  # as used for the residuals (refined if refined)
    hand_refinement: dict | None = None  # HandPoseRefiner.report() when refinement ran
    lifted: np.ndarray | None = None  # (4, R, R, R) uint8 lifted evidence, for lifted models
    precision: dict | None = None  # models.precision.precision_report of the run
    # the frames of the grasp this reconstruction fused (the reference first): stamp, whether
    # it was fused, why not, its viewpoint's angle from the reference's (frames.frame_report)
    frames: tuple[dict, ...] = ()
    # the version of the Stage A folder that made it (its stage_a.json; CHANGELOG.md)
    model_version: str = UNVERSIONED

    @property
    def views(self) -> int:
        """How many frames' evidence went into the reconstruction (1: the reference alone)."""
        return max(1, sum(1 for f in self.frames if f.get("fused")))

    @property
    def quaternion(self) -> np.ndarray:
        """(x, y, z, w) of :attr:`rotation`."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        w, x, y, z = trimesh.transformations.quaternion_from_matrix(m)
        return np.array([x, y, z, w])

    def pose_dict(self) -> dict:
        """JSON form of the pose and the physical residuals."""
        return {
            "model_version": self.model_version,
            "frame_id": self.frame_id,
            "stamp_ns": self.stamp_ns,
            "position_m": self.position.tolist(),
            "orientation_xyzw": self.quaternion.tolist(),
            "rotation": self.rotation.tolist(),
            "extents_m": self.extents.tolist(),
            "convention": "centroid; principal axes by decreasing extent, first two towards "
            "camera +x/+y, right-handed",
            "interpenetration_cm3": self.interpenetration_cm3,
            "contact_residual_mm": self.contact_residual_mm,
            "energies": self.energies,
            "best": self.best,
            "seed": self.seed,
            "used_touch": self.used_touch,
            "timings_ms": self.timings_ms,
            "hand_refinement": self.hand_refinement,
            "precision": self.precision,
            "camera_T_root": None if self.camera_T_root is None else self.camera_T_root.tolist(),
            "views": self.views,
            "frames": list(self.frames),
        }


def principal_pose(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, ...]:
    """(centroid, rotation, extents) of a closed mesh (module docstring convention)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    centroid = mesh.center_mass if mesh.is_volume else vertices.mean(axis=0)
    pts = vertices - centroid
    _, vecs = np.linalg.eigh(np.cov(pts.T))
    # principal directions; ordered by their extent (max − min along the axis), which need not
    # follow the variance order (a handle adds extent but little variance)
    local = pts @ vecs
    order = np.argsort(-(local.max(axis=0) - local.min(axis=0)), kind="stable")
    axes = vecs[:, order].copy()
    for i in (0, 1):
        if axes[i, i] < 0:
            axes[:, i] *= -1
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    local = pts @ axes
    return centroid, axes, local.max(axis=0) - local.min(axis=0)
