"""The examples of ``physgen train flow``: object latents from the pre-encoded sidecar (or
encoded as the example is made, ``train/loader_latents.py``), the
conditions (canvas, masks, hand latent, touch tensor, hand SDF, lifted evidence) from the
dataset, computed with the functions the live path calls.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from physgen_ros.data.grasp_views import GraspViews
from physgen_ros.data.storage import ShardedDataset
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.fused import (
    FrameEvidence,
    fused_contacts,
    fused_lifted_evidence,
    relative_pose,
)
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.lifted import depth_anchor
from physgen_ros.touch.contacts import touch_tensor
from physgen_ros.train.flow_config import STAGES
from physgen_ros.train.latents import check_latents
from physgen_ros.train.reflow_pairs import ReflowPairs, pair_noise


def _pool_to(x: torch.Tensor, size: int, where: str) -> torch.Tensor:
    """``(C, s, s[, s])`` → ``(C, size, …)`` by average pooling with the integer ratio s / size."""
    s = x.shape[-1]
    if s % size:
        raise ValueError(f"{where}: size {s} is not a multiple of the model's {size}")
    if s == size:
        return x
    pool = F.avg_pool3d if x.ndim == 4 else F.avg_pool2d
    return pool(x[None], s // size)[0]


class FlowExamples(Dataset):
    """Flow-training examples: latents from the sidecar, conditions from the dataset.

    ``ds[i]`` is a dict of float32 tensors: ``x0`` ``(C, r, r, r)`` (object latent);
    ``image`` ``(3, W, W)`` in [0, 1] (I in pretraining, I_o = I ⊙ M_o in finetuning);
    ``object_mask``, ``hand_mask`` ``(1, W, W)``; and in finetuning ``hand_latent``
    ``(C, r, r, r)``, ``touch`` T = [C, D] ``(2, R, R, R)`` on the sample's placement at the
    VAE resolution R, and (``hand_sdf=True``) ``hand_sdf`` ``(1, R, R, R)``; with
    ``lifted=True`` (both stages) ``lifted`` ``(4, R, R, R)``, the lifted mask evidence of the
    sample's raw masks, intrinsics and placement (``physgen_ros.geometry.lifted``, the function the
    live path calls); ``(5, R, R, R)`` with ``lifted_depth_prior`` (the depth prior around
    the sample's contacts, else its fingertips; its fingertips always with ``touch=False``).

    Parameters
    ----------
    roots, latent_roots : sequences of paths
        Dataset folders and their latent folders (same order); latents are checked against
        ``vae_id`` (:func:`~physgen_ros.train.latents.vae_fingerprint`). Empty with
        ``encoder``.
    stage : str
        ``"pretrain"`` or ``"finetune"`` (every sample must then be a grasp scene).
    resolution : int
        The VAE resolution R (stored grids are pooled to it).
    canvas : int
        The model's image canvas W (stored canvases are pooled to it).
    max_views : int
        With the lifted stream: each example fuses the lifted evidence (and the contacts) of
        n frames of its grasp, n drawn uniformly from 1..max_views per example (``torch``'s
        generator, seeded by the trainer), the other n − 1 views drawn from its grasp's
        views in the folder (``geometry.fused``, the function the live path calls), so one
        frame keeps working as well as several. 1: the single-view evidence.
    encoder : SampleEncoder, optional
        Encode each example's latents from its stored grids
        (:class:`~physgen_ros.train.loader_latents.SampleEncoder`) instead of reading a sidecar.
    touch : bool
        Whether the model reads touch (``HandTouchConfig.reads_touch``). False (the no-touch
        and vision-only ablations): no contact reaches any input, the lifted depth prior
        included, which is then anchored at the fingertips as the live path anchors it with
        no tactile source. The ``touch`` tensor is still returned: such a model ignores it,
        and the training's contact term L_C is a loss, not an input (one recipe for all
        variants).
    """

    def __init__(
        self,
        roots: Sequence[str | Path],
        latent_roots: Sequence[str | Path],
        vae_id: dict[str, Any],
        stage: str,
        resolution: int,
        canvas: int,
        hand_sdf: bool = True,
        masks: bool = True,
        lifted: bool = False,
        lifted_depth_prior: bool = False,
        pair_roots: Sequence[str | Path] = (),
        max_views: int = 1,
        encoder: Callable[[dict, str], dict] | None = None,
        touch: bool = True,
    ) -> None:
        if not roots:
            raise ValueError("no dataset folders given")
        if encoder is not None and latent_roots:
            raise ValueError("give latent folders or an encoder, not both")
        if encoder is None and len(roots) != len(latent_roots):
            raise ValueError(f"{len(roots)} dataset folders but {len(latent_roots)} latent folders")
        if stage not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
        self.stage, self.resolution, self.canvas = stage, int(resolution), int(canvas)
        self.with_hand_sdf, self.masks, self.lifted = bool(hand_sdf), bool(masks), bool(lifted)
        self.depth_prior, self.touch_inputs = bool(lifted_depth_prior), bool(touch)
        if max_views < 1:
            raise ValueError(f"max_views must be ≥ 1, got {max_views}")
        self.max_views = int(max_views)
        self.sets = [ShardedDataset(r) for r in roots]
        self.views = [GraspViews(ds) for ds in self.sets] if self.max_views > 1 else None
        self.encoder = encoder
        self.latents = None if encoder is not None else [
            check_latents(lr, ds, vae_id) for lr, ds in zip(latent_roots, self.sets, strict=True)
        ]
        if stage == "finetune":
            for ds in self.sets:
                other = sum(ds.metadata(i).get("kind") != "grasp" for i in range(len(ds)))
                if other:
                    raise ValueError(
                        f"{ds.root}: {other} of {len(ds)} samples are not grasp "
                        "scenes; finetuning needs hands and contacts"
                    )
        self.pairs = None
        if pair_roots:
            if len(pair_roots) != len(roots):
                raise ValueError(f"{len(roots)} dataset folders but {len(pair_roots)} "
                                 "pairs folders")
            self.pairs = [ReflowPairs(p, ds, vae_id) for p, ds in zip(pair_roots, self.sets,
                                                                       strict=True)]
        self.index = [(d, i) for d, ds in enumerate(self.sets) for i in range(len(ds))
                      if self.pairs is None or i in self.pairs[d]]

    def draw_frames(self, d: int, i: int, generator: torch.Generator | None = None) -> list[int]:
        """The other views of sample ``i``'s grasp (indices in set ``d``) an example fuses: n
        drawn from 1..max_views, then n − 1 of the grasp's other views (class docstring)."""
        if self.views is None:
            return []
        group = self.views[d].group(i)
        n = int(torch.randint(1, min(self.max_views, len(group)) + 1, (), generator=generator))
        if n == 1:
            return []
        rest = [k for k in group if k != i]
        return [rest[k] for k in torch.randperm(len(rest), generator=generator)[: n - 1].tolist()]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, j: int) -> dict[str, torch.Tensor]:
        d, i = self.index[j]
        # a reflow pair fuses the frames its teacher sample was made from, so the student
        # learns (ε, x0) under the teacher's condition; otherwise a fresh draw
        frames = self.pairs[d].frames(i) if self.pairs is not None else self.draw_frames(d, i)
        return self.example(d, i, frames)

    def example(self, d: int, i: int, frames: Sequence[int] = ()) -> dict[str, torch.Tensor]:
        """Sample ``i`` of set ``d`` as a training example fusing the views ``frames`` of its
        grasp (indices in the same set) into its lifted evidence."""
        arrays, meta = self.sets[d][i]
        where = f"{self.sets[d].root} sample {i}"
        lat = self.encoder(arrays, where) if self.encoder is not None else self.latents[d][i][0]
        image = torch.from_numpy(arrays["cond_image"].astype(np.float32) / 255.0).permute(2, 0, 1)
        m_o = torch.from_numpy(arrays["cond_object_mask"].astype(np.float32))[None]
        m_h = torch.from_numpy(arrays["cond_hand_mask"].astype(np.float32))[None]
        if self.stage == "finetune":
            image = image * m_o  # I_o = I ⊙ M_o
        out = {
            "x0": torch.from_numpy(lat["object_latent"].astype(np.float32)),
            "image": _pool_to(image, self.canvas, where),
        }
        if self.pairs is not None:  # reflow: the teacher's sample and the noise it came from
            x0, seed = self.pairs[d][i]
            out["x0"] = torch.from_numpy(x0)
            out["eps"] = pair_noise(seed, x0.shape)
        if self.masks or self.stage == "finetune":
            out["object_mask"] = _pool_to(m_o, self.canvas, where)
            out["hand_mask"] = _pool_to(m_h, self.canvas, where)
        placement = GridPlacement.from_dict({**meta["placement"], "resolution": self.resolution})
        others = [self.sets[d][k] for k in frames] if self.lifted else []
        if self.lifted:
            out["lifted"] = torch.from_numpy(
                sample_lifted_evidence(arrays, meta, placement, self.depth_prior, others,
                                       with_contacts=self.touch_inputs))
        if self.stage == "finetune":
            if "hand_latent" not in lat:
                raise ValueError(f"{where}: no hand latent (a grasp sample without hand_sdf?)")
            out["hand_latent"] = torch.from_numpy(lat["hand_latent"].astype(np.float32))
            out["touch"] = torch.from_numpy(touch_tensor(arrays["contact_points"], placement))
            if self.with_hand_sdf:
                sdf = torch.from_numpy(arrays["hand_sdf"].astype(np.float32))[None]
                out["hand_sdf"] = _pool_to(sdf, self.resolution, where)
        return out


def sample_lifted_evidence(
    arrays: dict[str, np.ndarray], meta: dict, placement: GridPlacement, depth_prior: bool = False,
    others: Sequence[tuple[dict, dict]] = (), with_contacts: bool = True,
) -> np.ndarray:
    """The lifted evidence of a stored sample (raw masks, intrinsics; ``placement`` at the
    resolution wanted): the same :func:`~physgen_ros.geometry.fused.fused_lifted_evidence`
    call as the live path's, fusing ``others`` (stored views of the same grasp) through the
    hand root. ``depth_prior``: with the fifth channel, anchored as the live path anchors it
    (the contacts, else the fingertips of the stored joints and ``camera_T_root``).
    ``with_contacts=False``: as if the views had no tactile source (the live path's
    ``drop=("touch",)``), for a model that does not read touch."""
    anchor = None
    ref_pose = np.asarray(meta["camera_T_root"]) if others else None

    def contacts_of(a: dict) -> np.ndarray | None:
        return a.get("contact_points") if with_contacts else None

    frames = [FrameEvidence(arrays["object_mask"], arrays.get("hand_mask"),
                            Intrinsics(**meta["intrinsics"]), None, contacts_of(arrays))]
    frames += [FrameEvidence(a["object_mask"], a.get("hand_mask"), Intrinsics(**m["intrinsics"]),
                             relative_pose(ref_pose, m["camera_T_root"]), contacts_of(a))
               for a, m in others]
    if depth_prior:
        contacts = fused_contacts(frames) if others else contacts_of(arrays)
        tips = None
        if contacts is None or not len(contacts):
            tips = stored_fingertips(meta)
        anchor = depth_anchor(contacts, tips)
    return fused_lifted_evidence(frames, placement, anchor)


_HANDS: dict[str, Any] = {}


def stored_fingertips(meta: dict) -> np.ndarray:
    """Camera-frame fingertips of a stored grasp sample (its hand's FK, cached per name)."""
    from physgen_ros.hand.model import HandModel

    if "joints" not in meta or "camera_T_root" not in meta:
        raise ValueError("a sample without contacts needs joints and camera_T_root for the "
                         "depth prior's fingertips")
    name = meta.get("hand", "icub_left_hand_mk3")
    if name not in _HANDS:
        _HANDS[name] = HandModel.from_description(name)
    return _HANDS[name].fingertip_positions(
        dict(meta["joints"]), np.asarray(meta["camera_T_root"])).numpy()
