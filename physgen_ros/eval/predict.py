"""One method's prediction on one observation, and the physics metrics against the truth.

Used by :func:`physgen_ros.eval.protocol.run_eval`; see its module for the methods. Every
prediction carries the *true* hand SDF on its own grid (the sample's joints and clean
``camera_T_root``), so the physics metrics score the physical truth, not the hand a method
believed in under hand-eye noise or after hand-pose refinement.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from physgen_ros.eval.baseline import geometric_baseline
from physgen_ros.geometry.fused import FrameEvidence, fused_contacts, relative_pose
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.sdf import sdf_to_mesh
from physgen_ros.inference.diagnostics import interpenetration_volume_cm3, mean_contact_residual_mm
from physgen_ros.inference.frame_alignment import aligned_pose
from physgen_ros.inference.frames import pose_frame


@dataclass(frozen=True, eq=False)
class Prediction:
    """A method's mesh and SDF (camera frame, m; its grid), the true hand on that grid."""

    vertices: np.ndarray
    faces: np.ndarray
    sdf: np.ndarray
    placement: GridPlacement
    true_hand_sdf: np.ndarray  # the clean hand posed on ``placement``'s grid
    timings_ms: dict[str, float]
    # the model's compute precision as resolved on this machine (fp32 / bf16; None: no
    # model): runs of one model in two precisions are close, not equal (docs/DEVELOPING.md)
    precision: str | None = None


class HandCache:
    """Hand models by name: the reconstructor's when it has one, else ``HandModel``."""

    def __init__(self, reconstructor: Any = None) -> None:
        self._models: dict[str, Any] = {}
        if reconstructor is not None:
            self._models[reconstructor.hand.name] = reconstructor.hand

    def get(self, name: str) -> Any:
        if name not in self._models:
            from physgen_ros.hand.model import HandModel

            self._models[name] = HandModel.from_description(name)
        return self._models[name]


def _clean_pose(meta: dict) -> np.ndarray:
    return np.asarray(meta["camera_T_root"], dtype=np.float64)


def predict_baseline(
    obs: Any, arrays: dict, meta: dict, hands: HandCache, frames: Sequence[Any] = (),
    depth_prior: str = "reference", align_m: float = 0.015,
) -> Prediction:
    """The baseline on ``obs`` (clean or noisy); the grid placement is the sample's own.
    ``frames``: other observations of the grasp (the multi-view carve), placed through their
    ``camera_T_root`` as the method believes it, corrected against each frame's hand mask
    within ``align_m`` as the model's frames are (``inference.frame_alignment``; 0: not)."""
    t0 = time.perf_counter()
    hand = hands.get(meta.get("hand", "icub_left_hand_mk3"))
    import torch

    placement = GridPlacement.from_dict(meta["placement"])
    stored = np.asarray(arrays["hand_sdf"], dtype=np.float32)
    camera_T_root = np.asarray(obs.camera_T_root, dtype=np.float64)
    with torch.no_grad():
        q = hand.joint_vector(dict(obs.joint_positions))
        tips = hand.fingertip_positions(q, camera_T_root).numpy()
    # hand-eye noise: the hand the baseline carves away is the one it believes in
    hand_sdf = (
        stored
        if np.array_equal(camera_T_root, _clean_pose(meta))
        else hand.posed_sdf_numpy(q, placement, camera_T_root)
    )
    contacts = (
        np.zeros((0, 3))
        if obs.contact_points is None
        else np.asarray(obs.contact_points, dtype=np.float64).reshape(-1, 3)
    )
    # every frame posed as the model's are (inference.frames): one hand render each serves
    # the pose correction against its hand mask and the carve in front of the seen fingers
    posed = [pose_frame(hand, None, o) for o in (obs, *frames)] if frames else []
    poses = [aligned_pose(p, align_m)[0] for p in posed]
    evidence = [p.evidence(relative_pose(poses[0], pose), p.hand_render()[1])
                for p, pose in zip(posed[1:], poses[1:], strict=True)]
    ref_depth = posed[0].hand_render()[1] if frames else None
    if evidence:
        contacts = fused_contacts([FrameEvidence(obs.object_mask, None, obs.intrinsics, None,
                                                 contacts), *evidence])
    t1 = time.perf_counter()
    sdf = geometric_baseline(
        obs.object_mask, obs.hand_mask, obs.intrinsics, placement, hand_sdf, contacts, tips,
        frames=evidence, depth_prior=depth_prior, hand_depth=ref_depth,
    )
    t2 = time.perf_counter()
    vertices, faces = sdf_to_mesh(sdf, placement)  # ValueError: no surface
    t3 = time.perf_counter()
    timings = {
        "hand_ms": (t1 - t0) * 1e3,
        "baseline_ms": (t2 - t1) * 1e3,
        "mesh_ms": (t3 - t2) * 1e3,
    }
    return Prediction(vertices, faces, sdf, placement, stored, timings)


def predict_model(
    obs: Any, meta: dict, reconstructor: Any, seed: int, k: int, guidance: bool, hands: HandCache,
    frames: Sequence[Any] = (), drop: Sequence[str] = (),
) -> Prediction:
    """The model on ``obs`` fusing ``frames``, guided or not, ``drop``'s inputs left out."""
    sampler = reconstructor.cfg.sampler
    if not guidance:
        sampler = replace(sampler, guidance=replace(sampler.guidance, enabled=False))
    # the protocol chose the frames (eval.multiview): every one is fused, however close
    fusion = replace(reconstructor.cfg.fusion, max_frames=1 + len(frames), min_view_angle_deg=0.0)
    rec = reconstructor.reconstruct(obs, seed=seed, k=k, sampler=sampler, frames=frames,
                                    fusion=fusion, drop=drop)
    if rec.views != 1 + len(frames):
        raise ValueError(f"only {rec.views} of {1 + len(frames)} frames could be fused: "
                         + "; ".join(f["reason"] for f in rec.frames if not f["fused"]))
    clean = _clean_pose(meta)
    if rec.camera_T_root is not None and np.array_equal(rec.camera_T_root, clean):
        true_hand = rec.hand_sdf
    else:  # noisy or refined hand pose: pose the true hand on the method's grid
        hand = hands.get(meta.get("hand", reconstructor.hand.name))
        true_hand = hand.posed_sdf_numpy(dict(meta["joints"]), rec.placement, clean)
    return Prediction(
        rec.vertices, rec.faces, rec.sdf, rec.placement, true_hand, dict(rec.timings_ms),
        (rec.precision or {}).get("resolved"),
    )


def physics_metrics(pred: Prediction, contacts: np.ndarray) -> dict[str, float]:
    """Interpenetration with the true hand; residual at the true contacts in the grid."""
    out = {
        "interpenetration_cm3": interpenetration_volume_cm3(
            pred.sdf, pred.true_hand_sdf, pred.placement
        )
    }
    inside = contacts[pred.placement.contains(contacts)] if len(contacts) else []
    out["contact_residual_mm"] = (
        mean_contact_residual_mm(pred.sdf, inside, pred.placement) if len(inside) else math.nan
    )
    return out


def trained_without(reconstructor: Any) -> tuple[str, ...]:
    """The inputs (``Reconstructor.reconstruct``'s ``drop``) a variant's flow model was
    trained without, which the evaluation leaves out for it too: a no-touch model is
    evaluated as if no tactile source were connected (no touch tensor, no contact term in
    its guidance), a vision-only one also without the hand stream (its model has none), as
    the inference-time ablations of the same names (``INPUT_DROPS``). The paper's variants
    see only what they were trained on; proprioception still places the grid and guides
    L_NI, as for ``ours_vision_only`` (without it nothing is metric). Models that read a
    part of T (contact-only, distance-only) keep every input."""
    hand = reconstructor.flow.cfg.hand
    if not hand.enabled:
        return ("hand", "touch")
    return () if hand.reads_touch else ("touch",)


def load_variants(
    cfg: Any, given: Mapping[str, Any] | None = None, progress: bool = False
) -> tuple[dict[str, Any], dict[str, str]]:
    """The variants' reconstructors (``given`` ones first, else loaded from their folders)
    and the skipped ones with their reasons."""
    loaded: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    for name, folder in cfg.variants.items():
        if given and name in given:
            loaded[name] = given[name]
            continue
        if not Path(folder).is_dir():
            skipped[name] = f"variant folder {folder} does not exist"
        else:
            from physgen_ros.inference.pipeline import Reconstructor

            try:
                loaded[name] = Reconstructor.from_checkpoint(folder)
            except (FileNotFoundError, ValueError) as exc:
                skipped[name] = f"variant folder {folder} could not be loaded: {exc}"
        if progress and name in skipped:
            print(f"[eval] skipping {name!r}: {skipped[name]}", flush=True)
    return loaded, skipped
