"""Input noise for the robustness runs of issue 8: what a real robot gets wrong.

Each :class:`NoiseSpec` perturbs the :class:`~physgen_ros.inference.pipeline.Observation` a method
is given; the ground truth (mesh, pose, hand, contacts) stays clean. The noise of one sample and
seed comes from :func:`noise_rng` (seeded by the seed, the sample index and the setting's name), so
every method sees the *same* noisy observation and a rerun sees it again.

Kinds (``magnitude`` in brackets):

- ``tactile`` [m]: i.i.d. Gaussian noise of standard deviation ``magnitude`` on each
  coordinate of each contact point (camera frame), so the 3-D displacement has RMS
  √3 · magnitude. Taxel localisation error; the hand pose is untouched.
- ``hand_eye`` [m]: a hand-eye calibration error, a rigid offset ``T`` applied in the camera
  frame, ``camera_T_root ← T · camera_T_root``: a translation of norm exactly ``magnitude``
  in a uniformly random direction and **no rotation**. Everything derived from FK through
  ``camera_T_root`` moves with it — the posed hand, its SDF, the fingertips and the contact
  points (which the robot computes from the taxels by FK) — while the image, and so the
  segmented hand mask, stay as they are.
- ``mask`` [px]: segmentation error of the object mask only: erosion or dilation (chosen with
  probability ½ each) by a disk of radius ``magnitude`` pixels, then a shift by an integer
  offset drawn uniformly from [−magnitude, magnitude]² pixels (pixels shifted in from outside
  the image are background). The RGB and the hand mask are unchanged. An erosion that empties
  a small mask makes the prediction invalid, as it would on the robot.

The geometric baseline reads the same noisy observation (masks, contacts, ``camera_T_root``
for its fingertips) and, under ``hand_eye`` noise, a hand SDF posed with the noisy
``camera_T_root`` (``HandModel.posed_sdf_numpy``), so both kinds of method get equal inputs.
One input stays clean for it: its grid placement is the sample's stored one (built from the
clean scene, as on clean inputs), whereas the model places its grid from the noisy masks and
FK — a small advantage of the baseline under hand-eye and mask noise.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

NOISE_KINDS = ("tactile", "hand_eye", "mask")
_UNITS = {"tactile": "m", "hand_eye": "m", "mask": "px"}


@dataclass(frozen=True)
class NoiseSpec:
    """One noise setting: ``name`` (tags the records), ``kind`` (:data:`NOISE_KINDS`) and
    ``magnitude`` (metres for tactile and hand_eye, pixels for mask; module docstring)."""

    name: str
    kind: str
    magnitude: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", str(self.name))
        object.__setattr__(self, "magnitude", float(self.magnitude))
        if not self.name or self.name == "clean":
            raise ValueError(f"noise name must be non-empty and not 'clean', got {self.name!r}")
        if self.kind not in NOISE_KINDS:
            raise ValueError(f"unknown noise kind {self.kind!r}; choose from {list(NOISE_KINDS)}")
        if not (math.isfinite(self.magnitude) and self.magnitude > 0):
            raise ValueError(f"noise {self.name!r}: magnitude must be > 0, got {self.magnitude}")
        if self.kind == "mask" and self.magnitude != round(self.magnitude):
            raise ValueError(
                f"noise {self.name!r}: mask magnitude is whole pixels, got {self.magnitude}"
            )

    @classmethod
    def from_dict(cls, data: dict) -> NoiseSpec:
        unknown = set(data) - {"name", "kind", "magnitude"}
        if unknown:
            raise ValueError(f"unknown noise keys: {sorted(unknown)}")
        return cls(**data)

    @property
    def unit(self) -> str:
        return _UNITS[self.kind]


def noise_rng(spec: NoiseSpec, sample: int, seed: int) -> np.random.Generator:
    """The generator of ``spec``'s noise on one sample and seed (independent of the order of
    the settings in the config: the name is hashed with CRC-32)."""
    return np.random.default_rng([int(seed), int(sample), zlib.crc32(spec.name.encode())])


def hand_eye_offset(magnitude: float, rng: np.random.Generator) -> np.ndarray:
    """(4, 4) pure translation of norm ``magnitude`` [m] in a uniformly random direction."""
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)  # isotropic Gaussian → uniform on the sphere
    offset = np.eye(4)
    offset[:3, 3] = magnitude * direction
    return offset


def perturb_mask(mask: Any, radius: int, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Erode or dilate a boolean ``(H, W)`` mask by a disk of ``radius`` px, then shift it by
    up to ``radius`` px per axis; returns the mask and ``{"op", "shift_px": [dx, dy]}``."""
    m = np.asarray(mask).astype(np.uint8)
    if m.ndim != 2:
        raise ValueError(f"mask must be (H, W), got shape {m.shape}")
    r = int(radius)
    if r < 1:
        raise ValueError(f"radius must be ≥ 1 px, got {radius}")
    op = "erode" if rng.random() < 0.5 else "dilate"
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    m = (cv2.erode if op == "erode" else cv2.dilate)(m, disk, borderValue=0)
    dx, dy = (int(d) for d in rng.integers(-r, r + 1, size=2))
    shifted = np.zeros_like(m)
    h, w = m.shape
    shifted[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)] = m[
        max(-dy, 0) : h + min(-dy, 0), max(-dx, 0) : w + min(-dx, 0)
    ]
    return shifted.astype(bool), {"op": op, "shift_px": [dx, dy]}


def perturb_observation(obs: Any, spec: NoiseSpec, rng: np.random.Generator) -> tuple[Any, dict]:
    """The observation ``spec`` turns ``obs`` into, and what was drawn (for the records).

    Parameters
    ----------
    obs : Observation
        Clean input (left unchanged); ``contact_points`` in the camera frame [m] when given.
    spec : NoiseSpec
    rng : numpy Generator
        :func:`noise_rng` of the sample and seed.

    Returns
    -------
    (Observation, dict) — the noisy copy and the draw (``hand_eye``: ``offset_m`` (3,);
    ``mask``: ``op`` and ``shift_px``; ``tactile``: ``contacts``, how many were perturbed).
    """
    contacts = (
        None
        if obs.contact_points is None
        else np.asarray(obs.contact_points, dtype=np.float64).reshape(-1, 3)
    )
    if spec.kind == "tactile":
        n = 0 if contacts is None else len(contacts)
        if n:
            contacts = contacts + rng.normal(0.0, spec.magnitude, size=contacts.shape)
        return replace(obs, contact_points=contacts), {"contacts": n}
    if spec.kind == "hand_eye":
        offset = hand_eye_offset(spec.magnitude, rng)
        camera_T_root = offset @ np.asarray(obs.camera_T_root, dtype=np.float64)
        if contacts is not None:
            contacts = contacts + offset[:3, 3]
        return (
            replace(obs, camera_T_root=camera_T_root, contact_points=contacts),
            {"offset_m": offset[:3, 3].tolist()},
        )
    mask, info = perturb_mask(obs.object_mask, int(spec.magnitude), rng)
    return replace(obs, object_mask=mask), info
