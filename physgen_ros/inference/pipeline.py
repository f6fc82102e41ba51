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

Several frames of one grasp (``frames``): each is validated and posed the same way
(``inference.frames``); the newest places the grid, and every frame's mask evidence and
contacts reach it through the hand root (``geometry.fused``); the sample is cut to the views'
hull and filled where two views' silhouettes are left uncovered (``geometry.coverage``). The
pose convention of the result: ``inference.reconstruction``.
"""

from __future__ import annotations

import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from physgen_ros.geometry.coverage import fill_silhouettes
from physgen_ros.geometry.fused import (
    carve_free_space,
    fused_contacts,
    fused_lifted_evidence,
    in_front_of_hand,
    relative_pose,
)
from physgen_ros.geometry.grid import DEFAULT_PADDING_VOXELS
from physgen_ros.geometry.lifted import depth_anchor
from physgen_ros.geometry.placement import placement_from_masks
from physgen_ros.geometry.sdf import sdf_to_mesh
from physgen_ros.hand.model import HandModel
from physgen_ros.inference.conditioning import build_conditioning
from physgen_ros.inference.diagnostics import interpenetration_volume_cm3, mean_contact_residual_mm
from physgen_ros.inference.frame_alignment import aligned_pose
from physgen_ros.inference.frames import Observation, PosedFrame, frame_report, pose_frame
from physgen_ros.inference.grasp_frames import FusionConfig, select_grasp_frames
from physgen_ros.inference.hand_refine import HandPoseRefiner
from physgen_ros.inference.reconstruction import UNVERSIONED, Reconstruction, principal_pose
from physgen_ros.inference.sampler import PhysicsTargets, sample
from physgen_ros.inference.sampler_config import SamplerConfig
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.precision import autocast, precision_report
from physgen_ros.models.vae import Decoder, StructureVAE
from physgen_ros.touch.contacts import touch_tensor
from physgen_ros.touch.sensor_file import HandSensors

__all__ = ["Observation", "Reconstruction", "Reconstructor", "ReconstructorConfig",
           "principal_pose"]

DEFAULT_SEED = 42  # the paper's default seed for qualitative results
DROPPABLE = frozenset({"touch", "hand"})  # inputs reconstruct() can leave out (its docstring)


@dataclass(frozen=True)
class ReconstructorConfig:
    """Inference settings (sampler defaults: TRELLIS's 25 steps, CFG 5 in [0.5, 1])."""

    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    k: int = 1
    seed: int = DEFAULT_SEED
    padding_voxels: float = DEFAULT_PADDING_VOXELS
    # several frames of one grasp (beyond the paper): which are fused, and the carve
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"k must be ≥ 1, got {self.k}")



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
        version: str = UNVERSIONED,
    ) -> None:
        self.version = version  # the folder's (stage_a.json), stamped on every result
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
        ``stage_a.json`` naming the model's version, the hand and the inference defaults the
        model was tuned with (``sampler``, ``k``, ``seed``; see ``train/ship.py``), and
        ``guidance_decoder/`` where the folder has one; ``overrides`` replace
        ReconstructorConfig fields."""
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
            if "fusion" in meta:  # what this model's fusion was tuned for (model_evidence)
                defaults["fusion"] = FusionConfig(**meta["fusion"])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{meta_path}: bad inference defaults ({exc})") from exc
        cfg = replace(ReconstructorConfig(), **{**defaults, **overrides})
        guide = None
        if (path / "guidance_decoder").is_dir():
            guide, _ = load_checkpoint(path / "guidance_decoder", expected_kind="sdf_decoder")
        elif cfg.sampler.guidance.decoder == "distilled":
            raise ValueError(f"{meta_path}: guidance.decoder is 'distilled' but {path} has no "
                             "guidance_decoder/")
        return cls(vae, flow, hand, sensors, cfg, guide, str(meta.get("version", UNVERSIONED)))

    # -------------------------------------------------------------- pipeline
    def pose_frames(
        self, obs: Observation, frames: Sequence[Observation] = (),
        fusion: FusionConfig | None = None,
    ) -> tuple[PosedFrame, list[tuple[PosedFrame, np.ndarray]], list[dict]]:
        """The reference frame posed (its ``ValueError`` is the request's), the frames of its
        grasp to fuse with their ``ref_T_frame`` (``grasp_frames``), and a report of every
        frame in the order given (the reference first)."""
        ref = pose_frame(self.hand, self.sensors, obs)
        report: list[dict | None] = [frame_report(obs, True, angle_deg=0.0)]
        posed, where = [], []
        for f in frames:
            try:
                posed.append(pose_frame(self.hand, self.sensors, f))
                where.append(len(report))
                report.append(None)
            except ValueError as exc:
                report.append(frame_report(f, False, f"not usable: {exc}"))
        fusion = fusion or self.cfg.fusion
        fused, entries = select_grasp_frames(ref, posed, fusion)
        for i, entry in zip(where, entries, strict=True):
            report[i] = entry
        if fused and fusion.align_max_shift_m > 0:
            at = {id(p): i for p, i in zip(posed, where, strict=True)}  # stamps may repeat
            fused = self._aligned(ref, fused, [report[0]] + [report[at[id(f)]] for f, _ in fused],
                                  fusion.align_max_shift_m)
        return ref, fused, report

    def _aligned(self, ref: PosedFrame, fused: list, entries: list[dict],
                 max_shift_m: float) -> list[tuple[PosedFrame, np.ndarray]]:
        """``fused`` with every ``ref_T_frame`` from poses corrected against each frame's
        hand mask (``frame_alignment``; the reference's too, for relating the frames only:
        its own reconstruction keeps its pose); each correction goes into its report entry
        (``entries``: the reference's, then one per fused frame)."""
        ref_pose, entries[0]["alignment"] = aligned_pose(ref, max_shift_m)
        out = []
        for (frame, _), entry in zip(fused, entries[1:], strict=True):
            pose, entry["alignment"] = aligned_pose(frame, max_shift_m)
            out.append((frame, relative_pose(ref_pose, pose)))
        return out

    def reconstruct(
        self,
        obs: Observation,
        seed: int | None = None,
        k: int | None = None,
        sampler: SamplerConfig | None = None,
        frames: Sequence[Observation] = (),
        fusion: FusionConfig | None = None,
        drop: Collection[str] = (),
    ) -> Reconstruction:
        """Reconstruct the held object of ``obs`` (raises ``ValueError`` on bad input).

        ``drop`` (the evaluation's inference-time ablations, :data:`DROPPABLE`): "touch"
        reconstructs as if no tactile source were connected (no touch tensor, no contact
        term: the live path without ``tactile``); "hand" skips the flow model's hand/touch
        stream (``FlowTransformer.encode`` with no hand latent, the vision-only variant's
        path). Proprioception still places the grid and guides L_NI: without it nothing is
        metric.

        ``frames``: earlier frames, newest first; those of ``obs``'s grasp (the object rigid
        in the hand, the fingers unchanged) worth fusing (``cfg.fusion``, ``grasp_frames``)
        lend their mask evidence and contacts to ``obs``'s grid through the hand root
        (``geometry.fused``). Every frame left out is named in ``Reconstruction.frames``
        with its reason; none given is the single-view path, unchanged. ``fusion``
        replaces ``cfg.fusion`` for this call.
        """
        timings: dict[str, float] = {}
        t0 = time.perf_counter()

        def lap(name: str) -> None:
            nonlocal t0
            now = time.perf_counter()
            timings[name] = round((now - t0) * 1e3, 1)
            t0 = now

        unknown = set(drop) - DROPPABLE
        if unknown:
            raise ValueError(f"cannot drop {sorted(unknown)}: choose from {sorted(DROPPABLE)}")
        if "touch" in drop:
            obs = replace(obs, contact_points=None, tactile=None)
            frames = [replace(f, contact_points=None, tactile=None) for f in frames]
        fusion = fusion or self.cfg.fusion
        ref, others, report = self.pose_frames(obs, frames, fusion)
        rgb, obj_mask, hand_mask = ref.rgb, ref.object_mask, ref.hand_mask
        camera_T_root, q, tips = ref.camera_T_root, ref.joints, ref.fingertips
        lap("hand_ms")

        placement, box_px = placement_from_masks(
            obj_mask | hand_mask,
            obs.intrinsics,
            ref.hand_vertices,
            tips,
            canvas=self.flow.cfg.image.canvas,
            padding_voxels=self.cfg.padding_voxels,
        )
        cond_images = build_conditioning(
            rgb, obj_mask, hand_mask & ~obj_mask, box_px, self.flow.cfg.image.canvas
        )
        evidence = [ref.evidence()] + [f.evidence(ref_T_f) for f, ref_T_f in others]
        contacts = fused_contacts(evidence) if others else ref.contacts
        # the function the data engine and training call on stored samples' masks; the depth
        # prior (a model with the fifth channel) is anchored on the contacts, else the
        # fingertips, as there and as the geometric baseline
        lifted = None
        model_reads_all = fusion.model_evidence == "fused" or not others
        if self.flow.cfg.lifted:
            anchor = depth_anchor(contacts, tips) if self.flow.cfg.lifted_depth_prior else None
            lifted = fused_lifted_evidence(evidence if model_reads_all else evidence[:1],
                                           placement, anchor)
        hand_sdf = self.hand.posed_sdf_numpy(q, placement, camera_T_root)
        used_touch = len(contacts) > 0 and bool(placement.contains(contacts).any())
        # No tactile source in any frame bypasses the touch encoder; one reporting no
        # contact is the no-contact T, as in training.
        has_touch = obs.has_touch or any(f.obs.has_touch for f, _ in others)
        touch = touch_tensor(contacts, placement) if has_touch else None
        lap("inputs_ms")

        sampler = sampler or self.cfg.sampler
        with torch.no_grad(), autocast(sampler.precision):
            hs = torch.from_numpy(hand_sdf)[None, None]
            hand_latent = None if "hand" in drop else self.vae.encode(hs, sample=False)[0]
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
        carve = fusion.carve_margin_voxels
        if others and carve is not None:
            # the views' hull: what any view saw through, and the space between each camera
            # and the fingers it sees (the posed hand's depth, one render a frame)
            # (one evidence object a frame from here on: each projects the grid once)
            seen = [ref.evidence(depth=ref.hand_render()[1])] + [
                f.evidence(ref_T_f, f.hand_render()[1]) for f, ref_T_f in others]
            free = (lifted if lifted is not None and model_reads_all
                    else fused_lifted_evidence(seen, placement))[2] > 0
            free |= in_front_of_hand(seen, placement, carve)
            sdf = carve_free_space(sdf, free, carve)
            if fusion.fill_min_views is not None:
                # behind an object pixel's ray the fingers are hull too (no view sees
                # through them): the posed hand's volume is not the object's
                sdf = fill_silhouettes(sdf, seen, placement, ~free & (hand_sdf > 0),
                                       fusion.fill_min_views)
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
            frames=tuple(report),
            model_version=self.version,
        )
