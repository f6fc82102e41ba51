"""The hand model: URDF geometry, batched differentiable forward kinematics, posed hand SDF.

Frames: the URDF root link is the hand's root frame; ``camera_T_root`` (4, 4) places it in the
camera optical frame (REP 103: x right, y down, z forward) [m] and comes from a mount
(``hand.mount``). Every link transform returned here is ``camera_T_link``:
``p_camera = camera_T_link · p_link``.

Joint input, everywhere in this module:

- a mapping joint name → angle [rad] (one configuration). Every actuated joint must be present
  (a missing encoder would silently place a finger at 0: ``ValueError``), names the hand does not
  have are rejected, NaN/inf rejected. Angles within ``joint_limit_tolerance`` of the URDF limits
  are clamped into them (encoder noise at the end stops); further out is an error (it usually
  means degrees, or the wrong hand). Use :meth:`HandModel.select` to pick the hand's joints out of
  a whole-robot joint_states mapping.
- a tensor ``(N,)`` or ``(B, N)`` in :attr:`HandModel.joint_names` order, taken as given (no
  clamping, so optimisation gradients are not cut at the limits); it must be finite.

The SDF follows the grid convention (``geometry/grid.py``): ``(R, R, R)`` laid out [z, y, x],
normalised units (metres / ``placement.half_extent``), negative inside.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytorch_kinematics as pk
import torch
import trimesh

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.link_sdf import (
    DEFAULT_PAD_M,
    DEFAULT_VOXEL_M,
    LinkSDF,
    build_link_sdf,
    default_cache_dir,
)
from physgen_ros.geometry.transforms import check_transform
from physgen_ros.geometry.urdf_mesh import load_urdf
from physgen_ros.hand.description import HandDescription
from physgen_ros.hand.mount import _strip_urdf
from physgen_ros.hand.sdf import posed_hand_sdf
from physgen_ros.resources import resolve_package_uri

JointInput = Mapping[str, float] | torch.Tensor


def _visual_mesh(link: Any, base_dir: Path) -> trimesh.Trimesh | None:
    """All visual geometry of a yourdfpy link merged into one mesh in the link frame [m]."""
    parts = []
    for vis in link.visuals:
        geo = vis.geometry
        if geo.box is not None:
            m = trimesh.creation.box(extents=geo.box.size)
        elif geo.cylinder is not None:
            m = trimesh.creation.cylinder(radius=geo.cylinder.radius, height=geo.cylinder.length,
                                          sections=64)
        elif geo.sphere is not None:
            m = trimesh.creation.icosphere(subdivisions=4, radius=geo.sphere.radius)
        elif geo.mesh is not None:
            m = trimesh.load(resolve_package_uri(geo.mesh.filename, base_dir), force="mesh")
            if geo.mesh.scale is not None:
                m.apply_scale(np.broadcast_to(np.asarray(geo.mesh.scale, float), (3,)))
        else:
            raise ValueError(f"link {link.name!r} has a visual with no supported geometry")
        if vis.origin is not None:
            m.apply_transform(vis.origin)
        parts.append(m)
    return trimesh.util.concatenate(parts) if parts else None


class HandModel:
    """A hand from a URDF: joint handling, batched differentiable FK, posed hand SDF.

    Parameters
    ----------
    urdf_path : path
        URDF with mesh/box/cylinder/sphere visuals; ``package://`` URIs are resolved.
    fingertip_links : sequence of str
        Links of the fingertips.
    fingertip_points : (F, 3) array_like, optional
        Fingertip points in their link frames [m]; by default the visual-mesh vertex farthest
        from each link's origin (the tip of a distal phalanx).
    palm_normal : (3,) array_like, optional
        Palm normal in the root frame (unit after normalisation).
    joint_limit_tolerance : float
        [rad], see the module docstring.
    sdf_pad_m, sdf_voxel_m : float
        Per-link SDF volume padding and voxel size [m].
    cache_dir : path or None
        Where link SDF volumes are cached (None: recompute, a few seconds for the iCub hand).
    name : str, optional
    """

    def __init__(
        self,
        urdf_path: str | Path,
        fingertip_links: tuple[str, ...] = (),
        fingertip_points: Any = None,
        palm_normal: Any = None,
        joint_limit_tolerance: float = 0.05,
        sdf_pad_m: float = DEFAULT_PAD_M,
        sdf_voxel_m: float = DEFAULT_VOXEL_M,
        cache_dir: str | Path | None = None,
        name: str | None = None,
    ) -> None:
        path = Path(urdf_path)
        self.urdf = load_urdf(path)
        self.name = name or self.urdf.robot.name
        self.root_link = self.urdf.base_link
        chain = pk.build_chain_from_urdf(_strip_urdf(path.read_bytes()))
        self.chain = chain.to(dtype=torch.float64)
        self.joint_names: tuple[str, ...] = tuple(self.chain.get_joint_parameter_names())
        lower, upper = self.chain.get_joint_limits()
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        if not (np.isfinite(joint_limit_tolerance) and joint_limit_tolerance >= 0):
            raise ValueError(
                f"joint_limit_tolerance must be ≥ 0 [rad], got {joint_limit_tolerance}"
            )
        self.joint_limit_tolerance = float(joint_limit_tolerance)

        meshes = {n: _visual_mesh(link, path.parent) for n, link in self.urdf.link_map.items()}
        self.link_meshes: dict[str, trimesh.Trimesh] = {n: m for n, m in meshes.items()
                                                         if m is not None}
        if not self.link_meshes:
            raise ValueError(f"{path}: no link has visual geometry")
        self.sdf_pad_m = float(sdf_pad_m)
        self.links: list[LinkSDF] = [
            build_link_sdf(n, m.vertices, m.faces, sdf_pad_m, sdf_voxel_m, cache_dir=cache_dir)
            for n, m in self.link_meshes.items()
        ]

        self.fingertip_links = tuple(fingertip_links)
        for link in self.fingertip_links:
            if link not in self.link_meshes:
                raise ValueError(f"fingertip link {link!r} is not a link with geometry")
        if fingertip_points is None:
            fingertip_points = [
                self.link_meshes[k].vertices[
                    np.argmax(np.linalg.norm(self.link_meshes[k].vertices, axis=1))]
                for k in self.fingertip_links
            ]
        pts = np.asarray(fingertip_points, dtype=np.float64).reshape(-1, 3)
        if len(pts) != len(self.fingertip_links) or not np.isfinite(pts).all():
            raise ValueError("fingertip_points must be finite, one (3,) point per fingertip link")
        self.fingertip_points = pts
        self.palm_normal = None if palm_normal is None else (
            np.asarray(palm_normal, float) / np.linalg.norm(palm_normal))
        # Set by from_description; None for a model built straight from a URDF.
        self.description: HandDescription | None = None

    @classmethod
    def from_description(
        cls, name_or_path: str | Path = "icub_left_hand_mk3", use_cache: bool = True,
        cache_dir: str | Path | None = None,
    ) -> HandModel:
        """Build from a hand description (``urdf/<name>.yaml`` or a path).

        Link SDF volumes are cached under ``cache_dir`` (default
        ``geometry.link_sdf.default_cache_dir()``) unless ``use_cache`` is False.
        """
        desc = HandDescription.load(name_or_path)
        model = cls(
            desc.urdf_path(), desc.fingertip_links, desc.fingertip_points, desc.palm_normal,
            desc.joint_limit_tolerance, desc.sdf_pad_m, desc.sdf_voxel_m,
            cache_dir=(cache_dir or default_cache_dir()) if use_cache else None, name=desc.name,
        )
        if model.root_link != desc.root_link:
            raise ValueError(
                f"{desc.name}: root_link {desc.root_link!r} is not the URDF root "
                f"{model.root_link!r}"
            )
        model.description = desc
        return model

    # ---------------------------------------------------------------- joints
    def select(self, joint_states: Mapping[str, float]) -> dict[str, float]:
        """The hand's joints out of a whole-robot name → angle mapping (others dropped)."""
        return {n: joint_states[n] for n in self.joint_names if n in joint_states}

    def joint_vector(self, joints: JointInput) -> torch.Tensor:
        """Validated joint angles as a float64 tensor ``(N,)`` or ``(B, N)`` [rad].

        See the module docstring for the rules; every violation raises ``ValueError``.
        """
        n = len(self.joint_names)
        if isinstance(joints, torch.Tensor):
            if joints.ndim not in (1, 2) or joints.shape[-1] != n:
                raise ValueError(f"joint tensor must have shape ({n},) or (B, {n}), got "
                                 f"{tuple(joints.shape)}")
            if not bool(torch.isfinite(joints).all()):
                raise ValueError("joint tensor contains NaN or infinite values")
            return joints.to(torch.float64)
        if not isinstance(joints, Mapping):
            raise ValueError(f"joints must be a name → angle mapping or a tensor, got "
                             f"{type(joints).__name__}")
        unknown = sorted(set(joints) - set(self.joint_names))
        if unknown:
            raise ValueError(f"unknown joint names for hand {self.name!r}: {unknown}")
        missing = [k for k in self.joint_names if k not in joints]
        if missing:
            raise ValueError(f"missing joints for hand {self.name!r}: {missing}")
        q = np.array([float(joints[k]) for k in self.joint_names])
        bad = [k for k, v in zip(self.joint_names, q, strict=True) if not np.isfinite(v)]
        if bad:
            raise ValueError(f"joint angles are NaN or infinite for {bad}")
        tol = self.joint_limit_tolerance
        out = [k for k, v, lo, hi in zip(self.joint_names, q, self.lower, self.upper, strict=True)
               if v < lo - tol or v > hi + tol]
        if out:
            raise ValueError(f"joint angles beyond the limits (± {tol} rad) for {out}; "
                             "are they in radians?")
        return torch.from_numpy(np.clip(q, self.lower, self.upper))

    # -------------------------------------------------------------------- FK
    def link_transforms(
        self, joints: JointInput, camera_T_root: Any = None
    ) -> dict[str, torch.Tensor]:
        """Pose of every link in the camera frame: ``{link: camera_T_link}``.

        Parameters
        ----------
        joints : mapping or tensor ``(N,)`` / ``(B, N)``
            Joint angles [rad] (module docstring).
        camera_T_root : (4, 4) or (B, 4, 4) array_like or tensor, optional
            Root link pose in the camera optical frame [m]; identity (results in the root frame)
            when None. Differentiable when given as a tensor that requires grad, e.g.
            ``T0 @ geometry.transforms.se3_exp(delta)``.

        Returns
        -------
        dict str → float64 tensor ``(4, 4)``, or ``(B, 4, 4)`` when either input is batched.
        Differentiable in the joint tensor and in ``camera_T_root``.
        """
        q = self.joint_vector(joints)
        root = self._root_pose(camera_T_root)
        batched = q.ndim == 2 or root.ndim == 3
        fk = self.chain.forward_kinematics(q.reshape(-1, len(self.joint_names)))
        out = {}
        for name, tf in fk.items():
            m = root @ tf.get_matrix()
            out[name] = m if batched else m[0]
        return out

    def fingertip_positions(self, joints: JointInput, camera_T_root: Any = None) -> torch.Tensor:
        """Fingertip points in the camera frame [m]: ``(F, 3)``, or ``(B, F, 3)`` when batched."""
        tfs = self.link_transforms(joints, camera_T_root)
        pts = torch.as_tensor(self.fingertip_points, dtype=torch.float64)
        cols = [tfs[k][..., :3, :3] @ p + tfs[k][..., :3, 3]
                for k, p in zip(self.fingertip_links, pts, strict=True)]
        if not cols:
            raise ValueError(f"hand {self.name!r} has no fingertip links")
        return torch.stack(cols, dim=-2)

    def _root_pose(self, camera_T_root: Any) -> torch.Tensor:
        """``camera_T_root`` as a float64 tensor ``(4, 4)`` or ``(B, 4, 4)``, validated."""
        if camera_T_root is None:
            return torch.eye(4, dtype=torch.float64)
        t = camera_T_root if isinstance(camera_T_root, torch.Tensor) else torch.as_tensor(
            np.asarray(camera_T_root, dtype=np.float64))
        if t.shape[-2:] != (4, 4) or t.ndim not in (2, 3):
            raise ValueError(f"camera_T_root must have shape (4, 4) or (B, 4, 4), got "
                             f"{tuple(t.shape)}")
        for m in t.reshape(-1, 4, 4):
            check_transform(m, "camera_T_root")
        return t.to(torch.float64)

    # ------------------------------------------------------------------- SDF
    def posed_sdf(
        self, joints: JointInput, placement: GridPlacement, camera_T_root: Any = None
    ) -> torch.Tensor:
        """Posed hand SDF on ``placement``, differentiable in joints and ``camera_T_root``.

        Parameters
        ----------
        joints : mapping or tensor ``(N,)``
            One configuration [rad].
        placement : GridPlacement
            The grid in the camera frame.
        camera_T_root : (4, 4) array_like or tensor, optional
            Root pose in the camera frame [m] (identity when None).

        Returns
        -------
        (R, R, R) float32 tensor, [z, y, x], normalised units, negative inside the hand.
        """
        tfs = self.link_transforms(joints, camera_T_root)
        if next(iter(tfs.values())).ndim != 2:
            raise ValueError("posed_sdf takes one configuration, not a batch")
        stacked = torch.stack([tfs[link.name] for link in self.links])
        return posed_hand_sdf(self.links, stacked, placement, self.sdf_pad_m)

    def posed_sdf_numpy(
        self, joints: JointInput, placement: GridPlacement, camera_T_root: Any = None
    ) -> np.ndarray:
        """:meth:`posed_sdf` without autograd (the live path), as a float32 ndarray."""
        with torch.no_grad():
            return self.posed_sdf(joints, placement, camera_T_root).numpy()

    def posed_mesh(self, joints: JointInput, camera_T_root: Any = None) -> trimesh.Trimesh:
        """All link meshes posed and merged, in the camera frame [m] (one configuration)."""
        tfs = self.link_transforms(joints, camera_T_root)
        parts = []
        for name, mesh in self.link_meshes.items():
            m = mesh.copy()
            m.apply_transform(tfs[name].detach().numpy())
            parts.append(m)
        return trimesh.util.concatenate(parts)
