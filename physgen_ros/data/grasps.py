"""Grasp synthesis with the hand model: optimise wrist pose and joint angles.

The paper takes grasps from a pretrained grasp network (DRO-Grasp) for other hands; none is
available here, so grasps are optimised directly through differentiable FK and SDFs:

- fingertip pads (the taxel patches of the sensor file) onto the object surface,
- no interpenetration: hand surface samples must stay outside the object,
- the palm facing the object, each pad facing the object.

All in the object's canonical frame [m]. Many candidates (random approach directions, rolls
and finger openings) are optimised as one batch; the valid ones are kept, best energy first,
distinct from each other, up to ``max_grasps``.

Validity (paper: "at least one contact and no hand–object interpenetration"), with the
thresholds we use:

- contact: a taxel within ``contact_mm`` = 2 mm of the object surface (|SDF| ≤ 2 mm); at least
  one;
- no interpenetration: no hand surface sample deeper than ``max_penetration_mm`` = 2 mm inside
  the object, and a voxelised hand ∩ object volume ≤ ``max_intersection_cm3`` = 0.2 cm³
  (2 mm voxels; a 2 mm deep, 1 cm² patch is 0.2 cm³).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.link_sdf import LinkSDF, build_link_sdf
from physgen_ros.geometry.transforms import se3_exp
from physgen_ros.hand.model import HandModel
from physgen_ros.touch.sensor_file import HandSensors


@dataclass(frozen=True)
class GraspConfig:
    """Grasp optimisation and validity thresholds (lengths in the names' units)."""

    candidates: int = 32
    steps: int = 200
    lr_pose: float = 4e-3
    lr_joints: float = 5e-2
    approach_gap_m: float = 0.02
    points_per_link: int = 96
    w_tip: float = 1.0
    w_penetration: float = 30.0
    w_palm: float = 0.02
    w_pad_facing: float = 0.02
    contact_mm: float = 2.0
    max_penetration_mm: float = 2.0
    max_intersection_cm3: float = 0.2
    check_voxel_mm: float = 2.0
    max_grasps: int = 10
    min_separation_m: float = 0.01

    def __post_init__(self) -> None:
        if self.candidates < 1 or self.steps < 0 or self.max_grasps < 1:
            raise ValueError("candidates and max_grasps must be ≥ 1, steps ≥ 0")
        if min(self.contact_mm, self.max_penetration_mm, self.check_voxel_mm) <= 0:
            raise ValueError("grasp thresholds must be positive")


@dataclass(frozen=True, eq=False)
class Grasp:
    """One valid grasp in the object's canonical frame.

    joints : {name: angle [rad]}; object_T_root : (4, 4) hand root pose [m];
    contact_taxels : (K, 2) int (sensor_id, taxel_id) of taxels in contact;
    contact_points : (K, 3) their positions in the object frame [m];
    penetration_mm : deepest hand sample inside the object (0 if none);
    intersection_cm3 : voxelised hand ∩ object volume; energy : final optimisation energy.
    """

    joints: dict[str, float]
    object_T_root: np.ndarray
    contact_taxels: np.ndarray
    contact_points: np.ndarray
    penetration_mm: float
    intersection_cm3: float
    energy: float

    def to_dict(self) -> dict:
        return {
            "joints": self.joints,
            "object_T_root": self.object_T_root.tolist(),
            "contact_taxels": self.contact_taxels.tolist(),
            "contact_points": self.contact_points.tolist(),
            "penetration_mm": self.penetration_mm,
            "intersection_cm3": self.intersection_cm3,
            "energy": self.energy,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Grasp:
        return cls(
            joints={k: float(v) for k, v in d["joints"].items()},
            object_T_root=np.asarray(d["object_T_root"], dtype=np.float64),
            contact_taxels=np.asarray(d["contact_taxels"], dtype=np.int64).reshape(-1, 2),
            contact_points=np.asarray(d["contact_points"], dtype=np.float64).reshape(-1, 3),
            penetration_mm=float(d["penetration_mm"]),
            intersection_cm3=float(d["intersection_cm3"]),
            energy=float(d["energy"]),
        )


def object_sdf_volume(mesh: trimesh.Trimesh, pad_m: float = 0.03) -> LinkSDF:
    """The object's SDF volume in its frame, queried differentiably by the optimiser.

    The padding covers the approach gap so the fingers feel the surface from outside; beyond it
    the field continues as an upper bound of the distance (``LinkSDF.sample``).
    """
    voxel = float(mesh.extents.max() + 2 * pad_m) / 64
    return build_link_sdf("object", mesh.vertices, mesh.faces, pad_m, voxel, max_resolution=72)


def _rotation_towards(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-9:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def _initial_poses(
    rng: np.random.Generator, mesh: trimesh.Trimesh, palm_normal: np.ndarray, n: int, gap: float
) -> np.ndarray:
    """Root poses ``(n, 4, 4)``: palm facing the object from random directions and rolls."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    centre = mesh.bounds.mean(axis=0)
    radius = 0.5 * float(np.linalg.norm(mesh.extents))
    for i in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        rot = _rotation_towards(palm_normal, -d)
        roll = rng.uniform(0, 2 * np.pi)
        axis_k = np.array([[0, d[2], -d[1]], [-d[2], 0, d[0]], [d[1], -d[0], 0]])
        roll_m = np.eye(3) + np.sin(roll) * axis_k + (1 - np.cos(roll)) * axis_k @ axis_k
        poses[i, :3, :3] = roll_m @ rot
        poses[i, :3, 3] = centre + d * (0.5 * radius + gap)
    return poses


def _link_samples(hand: HandModel, n: int, seed: int) -> dict[str, torch.Tensor]:
    """``n`` surface samples per link, in the link frame (float64)."""
    out = {}
    for k, (name, mesh) in enumerate(hand.link_meshes.items()):
        pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed + k)
        out[name] = torch.as_tensor(pts, dtype=torch.float64)
    return out


def _to_frame(tf: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Apply ``(B, 4, 4)`` transforms to ``(P, 3)`` points → ``(B, P, 3)``."""
    return pts @ tf[:, :3, :3].transpose(1, 2) + tf[:, None, :3, 3]


class _Energy:
    """The grasp energy of a batch of (root twist, joint logits)."""

    def __init__(
        self,
        hand: HandModel,
        sensors: HandSensors,
        sdf: LinkSDF,
        seed: int,
        cfg: GraspConfig,
        centre: np.ndarray,
    ) -> None:
        self.hand, self.sdf, self.cfg = hand, sdf, cfg
        self.samples = _link_samples(hand, cfg.points_per_link, seed)
        self.pads = [
            (s.link, torch.as_tensor(s.positions.mean(0)), torch.as_tensor(s.normals.mean(0)))
            for s in sensors.sensors
        ]
        self.lower = torch.as_tensor(hand.lower)
        self.upper = torch.as_tensor(hand.upper)
        self.centre = torch.as_tensor(centre, dtype=torch.float64)
        self.palm_normal = torch.as_tensor(hand.palm_normal, dtype=torch.float64)

    def joints(self, logits: torch.Tensor) -> torch.Tensor:
        return self.lower + (self.upper - self.lower) * torch.sigmoid(logits)

    def query(self, pts: torch.Tensor) -> torch.Tensor:
        return self.sdf.sample(pts.to(torch.float32)).to(torch.float64)

    def __call__(self, root: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        """Energy per candidate ``(B,)``."""
        tfs = self.hand.link_transforms(self.joints(logits), root)
        cfg = self.cfg
        tip, facing = [], []
        for link, c, n in self.pads:
            p = tfs[link][:, :3, :3] @ c + tfs[link][:, :3, 3]  # (B, 3)
            nw = tfs[link][:, :3, :3] @ n
            tip.append(self.query(p) ** 2)
            out = p - self.centre
            facing.append(torch.relu((nw * out).sum(-1) / out.norm(dim=-1).clamp(min=1e-6)))
        e_tip = torch.stack(tip, -1).mean(-1) / 0.01**2
        e_face = torch.stack(facing, -1).mean(-1)
        pen = [torch.relu(-self.query(_to_frame(tfs[k], p))) for k, p in self.samples.items()]
        e_pen = (torch.cat(pen, -1) ** 2).mean(-1) / 0.001**2
        palm_dir = root[:, :3, :3] @ self.palm_normal
        to_obj = self.centre - root[:, :3, 3]
        e_palm = 1 - (palm_dir * to_obj).sum(-1) / to_obj.norm(dim=-1).clamp(min=1e-6)
        return (
            cfg.w_tip * e_tip
            + cfg.w_penetration * e_pen
            + cfg.w_palm * e_palm
            + cfg.w_pad_facing * e_face
        )


def _intersection_cm3(
    hand: HandModel,
    sdf: LinkSDF,
    joints: dict,
    root: np.ndarray,
    mesh: trimesh.Trimesh,
    voxel_mm: float,
) -> float:
    """Voxelised hand ∩ object volume [cm³] on a grid over the object's bounding box."""
    lo, hi = mesh.bounds
    half = 0.5 * float((hi - lo).max()) + 0.004
    res = int(np.clip(np.ceil(2 * half / (voxel_mm * 1e-3)), 16, 128))
    placement = GridPlacement(center=0.5 * (lo + hi), half_extent=half, resolution=res)
    hand_sdf = hand.posed_sdf_numpy(joints, placement, root)
    pts = torch.as_tensor(placement.metric_points(), dtype=torch.float32)
    with torch.no_grad():
        obj = sdf.sample(pts.reshape(-1, 3)).reshape(hand_sdf.shape).numpy()
    return float(((hand_sdf < 0) & (obj < 0)).sum() * placement.voxel_size**3 * 1e6)


def synthesize_grasps(
    hand: HandModel,
    sensors: HandSensors,
    mesh: trimesh.Trimesh,
    seed: int,
    cfg: GraspConfig | None = None,
    volume: LinkSDF | None = None,
) -> list[Grasp]:
    """Valid grasps of ``mesh`` (canonical frame, metres), best first, at most ``max_grasps``.

    ``volume`` is the mesh's SDF volume when the caller already has one (the data engine's
    ``posed_sdf.ObjectVolume.volume``); by default :func:`object_sdf_volume` builds it.

    Raises ``ValueError`` for an empty or non-finite mesh; returns an empty list when no
    candidate is valid (the caller decides whether to retry with another seed).
    """
    cfg = cfg or GraspConfig()
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError("grasp synthesis needs a non-empty trimesh.Trimesh")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError("object mesh has NaN or infinite vertices")
    if hand.palm_normal is None:
        raise ValueError(f"hand {hand.name!r} has no palm_normal; set it in its description")
    rng = np.random.default_rng(seed)
    sdf = object_sdf_volume(mesh) if volume is None else volume
    centre = mesh.bounds.mean(axis=0)
    energy = _Energy(hand, sensors, sdf, seed, cfg, centre)

    init = torch.as_tensor(
        _initial_poses(rng, mesh, hand.palm_normal, cfg.candidates, cfg.approach_gap_m)
    )
    xi = torch.zeros(cfg.candidates, 6, dtype=torch.float64, requires_grad=True)
    opening = rng.uniform(-2.0, -0.5, size=(cfg.candidates, 1))
    logits = torch.as_tensor(opening + 0.2 * rng.normal(size=(cfg.candidates, len(hand.lower))))
    logits.requires_grad_(True)
    opt = torch.optim.Adam(
        [{"params": [xi], "lr": cfg.lr_pose}, {"params": [logits], "lr": cfg.lr_joints}]
    )
    for _ in range(cfg.steps):
        opt.zero_grad()
        e = energy(init @ se3_exp(xi), logits)
        e.sum().backward()
        opt.step()

    with torch.no_grad():
        root = init @ se3_exp(xi)
        final = energy(root, logits).numpy()
        q = energy.joints(logits).numpy()
        tfs = hand.link_transforms(torch.as_tensor(q), root)
        dense = _link_samples(hand, 4 * cfg.points_per_link, seed + 1000)
        depth = (
            torch.stack(
                [
                    torch.relu(-energy.query(_to_frame(tfs[k], p))).amax(-1)
                    for k, p in dense.items()
                ],
                -1,
            )
            .amax(-1)
            .numpy()
        )
        taxels = []
        for s in sensors.sensors:
            pts = _to_frame(tfs[s.link], torch.tensor(s.positions))
            taxels.append((s, pts.numpy(), energy.query(pts).abs().numpy()))

    grasps: list[Grasp] = []
    for b in np.argsort(final):
        if len(grasps) >= cfg.max_grasps:
            break
        if depth[b] * 1e3 > cfg.max_penetration_mm:
            continue
        ids, pts = [], []
        for s, p, d in taxels:
            hit = d[b] <= cfg.contact_mm * 1e-3
            ids += [(s.sensor_id, int(t)) for t in s.taxel_ids[hit]]
            pts += list(p[b][hit])
        if not ids:
            continue
        pose = root[b].numpy()
        if any(
            np.linalg.norm(pose[:3, 3] - g.object_T_root[:3, 3]) < cfg.min_separation_m
            for g in grasps
        ):
            continue
        joints = dict(zip(hand.joint_names, q[b].tolist(), strict=True))
        inter = _intersection_cm3(hand, sdf, joints, pose, mesh, cfg.check_voxel_mm)
        if inter > cfg.max_intersection_cm3:
            continue
        grasps.append(
            Grasp(
                joints,
                pose,
                np.asarray(ids, dtype=np.int64).reshape(-1, 2),
                np.asarray(pts).reshape(-1, 3),
                float(depth[b] * 1e3),
                inter,
                float(final[b]),
            )
        )
    return grasps
