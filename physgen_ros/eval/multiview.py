"""Frames of one grasp for the evaluation by number of views (``EvalConfig.views``).

The data engine renders every grasp from several random viewpoints, stored one after the
other. A reference sample fused with n frames uses itself and the next n − 1 views of its
grasp in folder order, wrapping around (deterministic; no choice by the outcome). Each extra
frame is what the robot would deliver for it (``sample_observation``: its own render, masks,
joints, ``camera_T_root`` and contacts); under input noise every frame gets its own draw
(``noise_rng`` of that frame's sample index), as on a robot whose chain errs anew each frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from physgen_ros.data.grasp_views import GraspViews
from physgen_ros.eval.noise import NoiseSpec, noise_rng, perturb_observation
from physgen_ros.geometry.fused import relative_pose, viewpoint_angle_deg

__all__ = ["GraspViews", "frame_observations", "view_angles_deg"]


def frame_observations(
    ds: Any, indices: list[int], spec: NoiseSpec | None, seed: int
) -> list[Any]:
    """The live path's observation of each frame (noisy under ``spec``, its own draw)."""
    from physgen_ros.data.samples import sample_observation

    out = []
    for i in indices:
        arrays, meta = ds[i]
        obs = sample_observation(arrays, meta)
        if spec is not None:
            obs, _ = perturb_observation(obs, spec, noise_rng(spec, i, seed))
        out.append(obs)
    return out


def view_angles_deg(ref_meta: dict, frame_metas: list[dict]) -> list[float]:
    """True angle [deg] between the reference camera's line of sight and each frame's, at
    the reference grid's centre (from the clean ``camera_T_root`` of each sample)."""
    ref = np.asarray(ref_meta["camera_T_root"], dtype=np.float64)
    centre = np.asarray(ref_meta["placement"]["center"], dtype=np.float64)
    return [
        viewpoint_angle_deg(relative_pose(ref, np.asarray(m["camera_T_root"])), centre)
        for m in frame_metas
    ]
