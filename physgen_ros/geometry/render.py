"""CPU renderer: embree ray casting (trimesh + embreex) of objects and a hand in the camera frame.

Conventions
-----------
- Camera optical frame (REP 103): x right, y down, z forward, metres. The camera sits at the
  origin looking along +z.
- Pinhole model: ``physgen_ros.geometry.camera.Intrinsics`` (OpenCV/ROS ``camera_info``
  conventions): a point (x, y, z) projects to ``u = fx x / z + cx``, ``v = fy y / z + cy``,
  and pixel (row v, column u) has its *centre* at integer (u, v): the ray of pixel [v, u]
  passes through ((u − cx) / fx, (v − cy) / fy, 1). So the K of a ROS CameraInfo can be used
  as is; a centred principal point is (W − 1) / 2. One ray per pixel (no anti-aliasing).
- Images are ``[row v, column u]``; ``depth`` is the camera-frame z [m] of the first hit,
  **0 where no surface is hit** (the ROS depth-image convention for "no reading").
- ``instance`` is 0 for background and ``k + 1`` for ``items[k]``.

Speed
-----
Every item is ray cast in its *own* frame (rays moved by the inverse pose) against the BVH
that trimesh caches on its mesh, and only over the pixels inside the item's projected bounding
box; the nearest hit over items wins. Building one merged embree scene per render instead
costs ~45–70 ms for a 40k-face hand plus an object here, against ~5 ms per cast: the cached
per-mesh BVHs are built once per mesh and reused over all views of a grasp. It also gives
the object's full (unoccluded) silhouette for free, which the occlusion ratio needs. So keep
passing the *same* trimesh objects with different poses; re-posing vertices rebuilds the BVH.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import trimesh

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.transforms import check_transform

ROLES = ("object", "hand")


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose T_world_camera (4, 4) of an optical-frame camera at ``eye`` looking at ``target``.

    Camera z points at the target, x = z × up (right), y = z × x (down, i.e. −up in the image).
    World → camera is ``np.linalg.inv`` of the result; an object at world pose T_world_obj has
    camera pose ``inv(T_world_camera) @ T_world_obj``.
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        raise ValueError("up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    pose[:3, 3] = eye
    return pose


class SurfaceColors(Protocol):
    """Surface colours evaluated at ray hits (e.g. ``data.appearance.Appearance``)."""

    def colors_at(
        self, mesh: trimesh.Trimesh, points: np.ndarray, face_index: np.ndarray
    ) -> np.ndarray:
        """RGB in [0, 1] ``(N, 3)`` at hit ``points`` ``(N, 3)`` [m, mesh frame] on faces
        ``face_index`` ``(N,)``."""
        ...


@dataclass(frozen=True, eq=False)
class SceneItem:
    """A mesh placed in the camera frame.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh in its own frame [m]; reuse the same object across renders (cached BVH).
    pose : (4, 4) array_like
        Rigid transform T_camera_item: item frame → camera optical frame.
    role : str
        ``"object"`` or ``"hand"`` (any occluder counted in the hand mask).
    appearance : SurfaceColors, optional
        Surface colours (``data.appearance.Appearance``); None → ``RenderConfig.hand_color``
        / ``object_color``.
    """

    mesh: trimesh.Trimesh
    pose: np.ndarray
    role: str = "object"
    appearance: SurfaceColors | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, trimesh.Trimesh) or len(self.mesh.faces) == 0:
            raise ValueError("mesh must be a non-empty trimesh.Trimesh")
        if self.role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {self.role!r}")
        object.__setattr__(self, "pose", check_transform(self.pose, "pose (a rigid transform)"))


@dataclass(frozen=True)
class RenderConfig:
    """Shading. Colours are RGB floats in [0, 1]; light directions in the camera frame.

    ``light_direction`` points *towards* the light (default: above-left of the camera, since y
    is down); None uses a headlight (light at the camera). Lambert + ambient, two-sided (back
    faces, e.g. inside a mug seen over its rim, are lit like front faces).
    """

    ambient: float = 0.35
    diffuse: float = 0.65
    light_direction: tuple[float, float, float] | None = (-0.3, -0.6, -1.0)
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hand_color: tuple[float, float, float] = (0.85, 0.72, 0.62)
    object_color: tuple[float, float, float] = (0.6, 0.6, 0.6)
    smooth_angle_deg: float = 15.0  # interpolated normals only within this of the face normal

    def __post_init__(self) -> None:
        if self.ambient < 0 or self.diffuse < 0 or self.ambient + self.diffuse <= 0:
            raise ValueError("ambient and diffuse must be ≥ 0 with a positive sum")
        if self.light_direction is not None and np.linalg.norm(self.light_direction) < 1e-9:
            raise ValueError("light_direction must be non-zero (or None for a headlight)")


@dataclass(frozen=True, eq=False)
class RenderResult:
    """Images of one render, all ``(H, W, ...)`` over [row v, column u].

    rgb : uint8 (H, W, 3); depth : float32 (H, W) camera z [m], 0 = background;
    instance : uint16 (H, W), 0 = background, k + 1 = items[k]; object_mask, hand_mask :
    bool (H, W) visible pixels of each role; object_full_mask : bool (H, W), the object
    silhouette with the hand removed (amodal); occlusion_ratio : float in [0, 1], the fraction of
    ``object_full_mask`` covered by the hand (0 when there is no hand or no object in view).
    """

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
    object_mask: np.ndarray
    hand_mask: np.ndarray
    object_full_mask: np.ndarray
    occlusion_ratio: float


@functools.lru_cache(maxsize=8)
def _unit_rays(camera: Intrinsics) -> np.ndarray:
    """Unit ray directions (H·W, 3) of every pixel, camera frame; cached per intrinsics."""
    d = camera.pixel_rays().reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)  # unit: hit t is a distance [m]
    d.setflags(write=False)  # shared between renders
    return d


def _pixel_box(camera: Intrinsics, mesh: trimesh.Trimesh, pose: np.ndarray) -> np.ndarray | None:
    """Flat indices of pixels whose rays may hit ``mesh``: its projected bounding box.

    Conservative: the projection of the 8 box corners bounds the projection of the box when
    all lie in front of the camera; otherwise every pixel is returned. None = not in view.
    """
    lo, hi = mesh.bounds
    corners = (
        np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        @ pose[:3, :3].T
        + pose[:3, 3]
    )
    if corners[:, 2].max() <= 0:
        return None
    if corners[:, 2].min() <= 1e-6:
        return np.arange(camera.width * camera.height)
    uv = camera.project(corners)
    u0, v0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 1, 0)
    u1 = min(int(np.ceil(uv[:, 0].max())) + 1, camera.width - 1)
    v1 = min(int(np.ceil(uv[:, 1].max())) + 1, camera.height - 1)
    if u0 > u1 or v0 > v1:
        return None
    rows, cols = np.arange(v0, v1 + 1), np.arange(u0, u1 + 1)
    return (rows[:, None] * camera.width + cols[None, :]).ravel()


def _cast(item: SceneItem, dirs_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast camera rays (origin 0, unit ``dirs_cam``) at one item, in the item's frame.

    Returns hit mask (N,), face index (N,) (−1 = miss) and distance t [m] along the ray (inf
    = miss). t is recomputed in float64 from the hit face's plane: embree works in float32.
    """
    rot, trans = item.pose[:3, :3], item.pose[:3, 3]
    origin = -rot.T @ trans  # camera centre in the item frame
    dirs = dirs_cam @ rot  # row-vector form of Rᵀ d
    origins = np.broadcast_to(origin, dirs.shape)
    tri = item.mesh.ray.intersects_first(origins, dirs)
    hit = tri >= 0
    t = np.full(len(dirs), np.inf)
    if hit.any():
        n = item.mesh.face_normals[tri[hit]]
        p0 = item.mesh.triangles[tri[hit], 0]
        denom = np.einsum("ij,ij->i", n, dirs[hit])
        safe = np.where(np.abs(denom) > 1e-12, denom, 1e-12)
        t[hit] = np.einsum("ij,ij->i", n, p0 - origin) / safe
    return hit, tri, t


def _shade(
    item: SceneItem, cfg: RenderConfig, dirs_cam: np.ndarray, t: np.ndarray, tri: np.ndarray
) -> np.ndarray:
    """Lambert + ambient colour (N, 3) of the pixels whose nearest hit is on ``item``."""
    rot, trans = item.pose[:3, :3], item.pose[:3, 3]
    mesh = item.mesh
    pts_local = (dirs_cam * t[:, None] - trans) @ rot  # hit points in the item frame
    n_face = mesh.face_normals[tri]
    # Smooth normals where the mesh approximates a smooth surface; faceted at sharp edges.
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], pts_local)
    n_smooth = np.einsum("nk,nkc->nc", bary, mesh.vertex_normals[mesh.faces[tri]])
    n_smooth /= np.linalg.norm(n_smooth, axis=1, keepdims=True) + 1e-12
    cos_lim = np.cos(np.radians(cfg.smooth_angle_deg))
    use = np.einsum("ij,ij->i", n_smooth, n_face) > cos_lim
    normal = np.where(use[:, None], n_smooth, n_face) @ rot.T  # to the camera frame
    facing = np.einsum("ij,ij->i", normal, dirs_cam)
    normal = normal * np.where(facing > 0, -1.0, 1.0)[:, None]  # two-sided: face the camera
    if cfg.light_direction is None:
        light = -dirs_cam
    else:
        light = np.broadcast_to(
            np.asarray(cfg.light_direction) / np.linalg.norm(cfg.light_direction), dirs_cam.shape
        )
    lambert = np.clip(np.einsum("ij,ij->i", normal, light), 0.0, 1.0)
    if item.appearance is not None:
        albedo = item.appearance.colors_at(mesh, pts_local, tri)
    else:
        color = cfg.hand_color if item.role == "hand" else cfg.object_color
        albedo = np.broadcast_to(np.asarray(color, dtype=np.float64), (len(t), 3))
    return albedo * (cfg.ambient + cfg.diffuse * lambert)[:, None]


def render(
    camera: Intrinsics, items: list[SceneItem], config: RenderConfig | None = None
) -> RenderResult:
    """Render a scene of objects and hands seen by ``camera`` (at the camera-frame origin).

    Parameters
    ----------
    camera : Intrinsics
        Pinhole intrinsics; the camera is at the origin of the camera optical frame.
    items : list of SceneItem
        Meshes with poses T_camera_item, roles and appearances; at most 65535.
    config : RenderConfig, optional
        Shading; defaults to ``RenderConfig()``.

    Returns
    -------
    RenderResult
    """
    cfg = RenderConfig() if config is None else config
    if not isinstance(camera, Intrinsics):
        raise ValueError("camera must be a physgen_ros.geometry.camera.Intrinsics")
    if not 0 < len(items) < 65536:
        raise ValueError(f"need 1–65535 scene items, got {len(items)}")
    n_pix = camera.width * camera.height
    dirs = _unit_rays(camera)
    best_t = np.full(n_pix, np.inf)
    best_item = np.full(n_pix, -1, dtype=np.int64)
    best_tri = np.full(n_pix, -1, dtype=np.int64)
    full_object = np.zeros(n_pix, dtype=bool)
    for k, item in enumerate(items):
        pix = _pixel_box(camera, item.mesh, item.pose)
        if pix is None:
            continue
        hit, tri, t = _cast(item, dirs[pix])
        if item.role == "object":
            full_object[pix[hit]] = True
        closer = hit & (t < best_t[pix])
        sel = pix[closer]
        best_t[sel], best_item[sel], best_tri[sel] = t[closer], k, tri[closer]

    # Everything below touches only hit pixels: most of an egocentric frame is background.
    hits = np.flatnonzero(best_item >= 0)
    hit_item = best_item[hits]
    rgb = np.empty((n_pix, 3), dtype=np.uint8)
    rgb[:] = np.round(np.clip(cfg.background, 0.0, 1.0) * 255.0).astype(np.uint8)
    for k, item in enumerate(items):
        sel = hits[hit_item == k]
        if len(sel):
            color = _shade(item, cfg, dirs[sel], best_t[sel], best_tri[sel])
            rgb[sel] = np.round(np.clip(color, 0.0, 1.0) * 255.0).astype(np.uint8)
    depth = np.zeros(n_pix, dtype=np.float32)
    depth[hits] = best_t[hits] * dirs[hits, 2]
    is_hand_item = np.array([item.role == "hand" for item in items])
    hand_mask = np.zeros(n_pix, dtype=bool)
    hand_mask[hits] = is_hand_item[hit_item]
    object_mask = np.zeros(n_pix, dtype=bool)
    object_mask[hits] = ~is_hand_item[hit_item]
    n_full = int(full_object.sum())
    ratio = float((full_object & hand_mask).sum() / n_full) if n_full else 0.0
    shape = (camera.height, camera.width)
    return RenderResult(
        rgb=rgb.reshape(*shape, 3),
        depth=depth.reshape(shape),
        instance=(best_item + 1).astype(np.uint16).reshape(shape),
        object_mask=object_mask.reshape(shape),
        hand_mask=hand_mask.reshape(shape),
        object_full_mask=full_object.reshape(shape),
        occlusion_ratio=ratio,
    )
