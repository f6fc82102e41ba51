"""Observation → Reconstruction: the one path the node, bag replay and the CLI share.

Steps (paper: "Real-world Dataset" for the placement, "Physical guidance at inference"):

1. validate the observation (sizes, masks, joints, extrinsics);
2. pose the hand by FK (``HandModel``) from the joints and ``camera_T_root``; render its mask
   when none is given (same renderer as the data engine);
3. place the grid from the masks (``geometry.placement.placement_from_masks``): the scene's
   image extent (hand ∪ object) back-projected at the fingertip depth, centred in x–y, the
   fingertip centroid centred in z;
4. the conditioning canvas, hand SDF, hand latent, touch tensor and (models with the lifted
   stream) the lifted mask evidence, with the functions the data engine uses
   (``conditioning``, ``HandModel.posed_sdf``, ``touch.contacts.touch_tensor``, ``lifted``);
5. guided sampling (``sampler.sample``, best of K seeds), decoding, marching cubes;
6. the mesh in metres in the camera frame, its pose, and the physical residuals.

Pose convention: ``position`` is the centroid of the reconstructed solid (camera frame, m);
``rotation`` has the principal axes of the solid as columns, ordered by decreasing extent,
the first two oriented towards +x and +y of the camera, the third their cross product (a
right-handed frame). Quaternions are (x, y, z, w).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.grid import DEFAULT_PADDING_VOXELS, GridPlacement
from physgen_ros.geometry.lifted import depth_anchor, lifted_evidence
from physgen_ros.geometry.placement import placement_from_masks
from physgen_ros.geometry.render import SceneItem, render
from physgen_ros.geometry.sdf import sdf_to_mesh
from physgen_ros.geometry.transforms import check_transform
from physgen_ros.hand.model import HandModel
from physgen_ros.inference.conditioning import build_conditioning
from physgen_ros.inference.diagnostics import interpenetration_volume_cm3, mean_contact_residual_mm
from physgen_ros.inference.hand_refine import HandPoseRefiner
from physgen_ros.inference.sampler import PhysicsTargets, SamplerConfig, sample
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.precision import autocast, precision_report
from physgen_ros.models.vae import Decoder, StructureVAE
from physgen_ros.touch.contacts import contacts_in_camera, touch_tensor
from physgen_ros.touch.sensor_file import HandSensors
from physgen_ros.touch.xela import TactileReadings

DEFAULT_SEED = 42  # the paper's default seed for qualitative results


@dataclass(frozen=True, eq=False)
class Observation:
    """One synchronised observation.

    rgb : (H, W, 3) uint8, rectified; object_mask : (H, W) bool, visible object pixels;
    hand_mask : (H, W) bool or None (rendered from FK when None); intrinsics : of the image;
    joint_positions : the hand's joints by name [rad]; camera_T_root : (4, 4) hand root pose in
    the camera optical frame [m]; contact_points : (K, 3) camera-frame contacts [m], or
    ``tactile`` readings to derive them from (FK of the sensor links); neither: touch-free.
    """

    rgb: np.ndarray
    object_mask: np.ndarray
    intrinsics: Intrinsics
    joint_positions: Mapping[str, float]
    camera_T_root: np.ndarray
    hand_mask: np.ndarray | None = None
    contact_points: np.ndarray | None = None
    tactile: TactileReadings | None = None
    stamp_ns: int = 0
    frame_id: str = "camera"


@dataclass(frozen=True)
class ReconstructorConfig:
    """Inference settings (sampler defaults: TRELLIS's 25 steps, CFG 5 in [0.5, 1])."""

    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    k: int = 1
    seed: int = DEFAULT_SEED
    padding_voxels: float = DEFAULT_PADDING_VOXELS

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"k must be ≥ 1, got {self.k}")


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


class Reconstructor:
    """Stage A inference for one hand: models, hand model, sensors and settings."""

    def __init__(
        self,
        vae: StructureVAE,
        flow: FlowTransformer,
        hand: HandModel,
        sensors: HandSensors | None,
        cfg: ReconstructorConfig | None = None,
        guide: Decoder | None = None,
    ) -> None:
        self.vae, self.flow = vae.eval(), flow.eval()
        self.guide = None if guide is None else guide.eval()  # the distilled guidance decoder
        for p in (*vae.parameters(), *flow.parameters(),
                  *(guide.parameters() if guide is not None else ())):  # inference only
            p.requires_grad_(False)
        self.hand, self.sensors = hand, sensors
        self.cfg = cfg or ReconstructorConfig()
        if vae.cfg.resolution != 64 or flow.cfg.latent_resolution != vae.cfg.resolution // 4:
            raise ValueError("VAE and flow model do not fit together (latent resolutions)")
        if guide is not None and (guide.cfg.resolution, guide.cfg.latent_channels) != (
                vae.cfg.resolution, vae.cfg.latent_channels):
            raise ValueError("the guidance decoder does not fit the VAE (its latent shape)")

    @classmethod
    def from_checkpoint(cls, path: str | Path, **overrides: Any) -> Reconstructor:
        """Load a Stage A folder: ``vae/`` and ``flow/`` checkpoints (the one loader) and
        ``stage_a.json`` naming the hand and the inference defaults the model was tuned with
        (``sampler``, ``k``, ``seed``; see ``train/ship.py``), and ``guidance_decoder/`` where
        the folder has one; ``overrides`` replace ReconstructorConfig fields."""
        import json

        from physgen_ros.models.checkpoint import load_checkpoint
        from physgen_ros.touch.sensor_file import load_sensor_file

        path = Path(path)
        meta_path = path / "stage_a.json"
        if not meta_path.is_file():
            raise FileNotFoundError(f"{meta_path} not found: not a Stage A checkpoint folder")
        meta = json.loads(meta_path.read_text())
        vae, _ = load_checkpoint(path / "vae", expected_kind="structure_vae")
        flow, _ = load_checkpoint(path / "flow", expected_kind="flow_transformer")
        hand = HandModel.from_description(meta.get("hand", "icub_left_hand_mk3"))
        sensors_path = hand.description.sensors_path() if hand.description else None
        sensors = load_sensor_file(sensors_path) if sensors_path else None
        defaults: dict[str, Any] = {}
        try:
            if "sampler" in meta:
                defaults["sampler"] = SamplerConfig.from_dict(meta["sampler"])
            for key in ("k", "seed"):
                if key in meta:
                    defaults[key] = int(meta[key])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{meta_path}: bad inference defaults ({exc})") from exc
        cfg = replace(ReconstructorConfig(), **{**defaults, **overrides})
        guide = None
        if (path / "guidance_decoder").is_dir():
            guide, _ = load_checkpoint(path / "guidance_decoder", expected_kind="sdf_decoder")
        elif cfg.sampler.guidance.decoder == "distilled":
            raise ValueError(f"{meta_path}: guidance.decoder is 'distilled' but {path} has no "
                             "guidance_decoder/")
        return cls(vae, flow, hand, sensors, cfg, guide)

    # ---------------------------------------------------------------- checks
    def _check(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rgb = np.asarray(obs.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be (H, W, 3), got shape {rgb.shape}")
        h, w = rgb.shape[:2]
        if (obs.intrinsics.height, obs.intrinsics.width) != (h, w):
            raise ValueError(
                f"image is {w}×{h} but camera_info says "
                f"{obs.intrinsics.width}×{obs.intrinsics.height}"
            )
        obj = np.asarray(obs.object_mask).astype(bool)
        if obj.shape != (h, w):
            raise ValueError(f"object mask is {obj.shape[::-1]}, image is {(w, h)}")
        if not obj.any():
            raise ValueError("the object mask is empty: no visible object pixels")
        pose = check_transform(obs.camera_T_root, "camera_T_root")
        return rgb, obj, pose

    # -------------------------------------------------------------- pipeline
    def reconstruct(
        self,
        obs: Observation,
        seed: int | None = None,
        k: int | None = None,
        sampler: SamplerConfig | None = None,
    ) -> Reconstruction:
        """Reconstruct the held object of ``obs`` (raises ``ValueError`` on bad input)."""
        timings: dict[str, float] = {}
        t0 = time.perf_counter()

        def lap(name: str) -> None:
            nonlocal t0
            now = time.perf_counter()
            timings[name] = round((now - t0) * 1e3, 1)
            t0 = now

        rgb, obj_mask, camera_T_root = self._check(obs)
        q = self.hand.joint_vector(dict(obs.joint_positions))  # names, NaN, limits
        with torch.no_grad():
            tips = self.hand.fingertip_positions(q, camera_T_root).numpy()
            link_tfs = self.hand.link_transforms(q, camera_T_root)
        hand_mesh = self.hand.posed_mesh(q, camera_T_root)
        if (hand_mesh.vertices[:, 2] <= 0.01).any() or (tips[:, 2] <= 0.01).any():
            raise ValueError(
                "the hand pose puts the hand at or behind the camera (z ≤ 1 cm): check "
                "camera_T_root / the mount and calibration"
            )
        hand_mask = obs.hand_mask
        if hand_mask is None:
            hand_mask = render(obs.intrinsics, [SceneItem(hand_mesh, np.eye(4), "hand")]).hand_mask
        hand_mask = np.asarray(hand_mask).astype(bool)
        if hand_mask.shape != obj_mask.shape:
            raise ValueError(
                f"hand mask is {hand_mask.shape[::-1]}, image is {obj_mask.shape[::-1]}"
            )
        lap("hand_ms")

        placement, box_px = placement_from_masks(
            obj_mask | hand_mask,
            obs.intrinsics,
            hand_mesh.vertices,
            tips,
            canvas=self.flow.cfg.image.canvas,
            padding_voxels=self.cfg.padding_voxels,
        )
        cond_images = build_conditioning(
            rgb, obj_mask, hand_mask & ~obj_mask, box_px, self.flow.cfg.image.canvas
        )
        contacts = self._contacts(obs, link_tfs)
        # the function the data engine and training call on a stored sample's masks; the
        # depth prior (a model with the fifth channel) is anchored on the contacts, else the
        # fingertips, as there and as the geometric baseline
        lifted = None
        if self.flow.cfg.lifted:
            anchor = depth_anchor(contacts, tips) if self.flow.cfg.lifted_depth_prior else None
            lifted = lifted_evidence(obj_mask, hand_mask, obs.intrinsics, placement, anchor)
        hand_sdf = self.hand.posed_sdf_numpy(q, placement, camera_T_root)
        used_touch = len(contacts) > 0 and bool(placement.contains(contacts).any())
        # A tactile source reporting no contact is still touch ("nothing is touched": the
        # no-contact T, as in training); no tactile source at all bypasses the touch encoder.
        has_touch = obs.contact_points is not None or obs.tactile is not None
        touch = touch_tensor(contacts, placement) if has_touch else None
        lap("inputs_ms")

        sampler = sampler or self.cfg.sampler
        with torch.no_grad(), autocast(sampler.precision):
            hs = torch.from_numpy(hand_sdf)[None, None]
            hand_latent = self.vae.encode(hs, sample=False)[0]
            image = torch.from_numpy(cond_images.visible_image).permute(2, 0, 1)[None]
            cond = self.flow.encode(
                image.float(),
                torch.from_numpy(cond_images.object_mask)[None, None],
                torch.from_numpy(cond_images.hand_mask)[None, None],
                hand_latent,
                None if touch is None else torch.from_numpy(touch)[None],
                None if lifted is None else torch.from_numpy(lifted)[None],
            )
        targets = PhysicsTargets(
            hand_sdf=hs,
            contacts=torch.from_numpy(touch[:1])[None]
            if touch is not None
            else torch.zeros_like(hs),
        )
        lap("encode_ms")

        refiner = None
        if sampler.refine.enabled:
            g = sampler.guidance
            refiner = HandPoseRefiner(
                hs, contacts, placement, sampler.refine, g.lambda_ni, g.lambda_c, g.tau
            )
        seed = self.cfg.seed if seed is None else int(seed)
        k = self.cfg.k if k is None else int(k)
        result = sample(
            self.flow, self.vae, cond, sampler, [seed + i for i in range(k)], targets, refiner,
            self.guide,
        )
        lap("sample_ms")
        if result.refine is not None:
            # the residuals are measured against the refined hand: exact FK SDF, moved contacts
            camera_T_root = refiner.correction() @ camera_T_root
            hand_sdf = self.hand.posed_sdf_numpy(q, placement, camera_T_root)
            contacts = refiner.contacts_moved_m()

        sdf = result.best_sdf()[0].numpy()
        try:
            vertices, faces = sdf_to_mesh(sdf, placement)
        except ValueError as exc:
            raise ValueError(f"the model produced no object surface ({exc})") from exc
        position, rotation, extents = principal_pose(vertices, faces)
        residual = mean_contact_residual_mm(sdf, contacts, placement) if used_touch else None
        inter = interpenetration_volume_cm3(sdf, hand_sdf, placement)
        lap("mesh_ms")
        return Reconstruction(
            vertices=vertices,
            faces=faces,
            sdf=sdf,
            placement=placement,
            position=position,
            rotation=rotation,
            extents=extents,
            interpenetration_cm3=inter,
            contact_residual_mm=residual,
            energies=result.ranked_energy.tolist(),
            best=result.best,
            seed=seed + result.best,
            used_touch=used_touch,
            timings_ms=timings,
            stamp_ns=obs.stamp_ns,
            frame_id=obs.frame_id,
            hand_sdf=hand_sdf,
            contact_points=contacts,
            camera_T_root=camera_T_root,
            hand_refinement=result.refine,
            lifted=None if lifted is None else lifted.astype(np.uint8),
            precision=precision_report(sampler.precision),
        )

    def _contacts(self, obs: Observation, link_tfs: dict) -> np.ndarray:
        """Camera-frame contact points from the observation (empty: none)."""
        if obs.contact_points is not None:
            pts = np.asarray(obs.contact_points, dtype=np.float64).reshape(-1, 3)
            if not np.isfinite(pts).all():
                raise ValueError("contact points contain NaN or infinite values")
            return pts
        if obs.tactile is not None:
            if self.sensors is None:
                raise ValueError(f"hand {self.hand.name!r} has no sensor file for tactile input")
            tfs = {k: v.numpy() for k, v in link_tfs.items()}
            return contacts_in_camera(self.sensors, obs.tactile, tfs)
        return np.zeros((0, 3))
