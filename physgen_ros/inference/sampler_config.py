"""The Stage A sampler's settings (``SamplerConfig`` and its ``GuidanceConfig``), its time grid
and its noise draws: what the checkpoint's ``stage_a.json``, the node's parameters, training
(reflow pairs) and the benchmarks share. The sampling itself, and the reasons behind each
setting, are in ``inference/sampler.py``'s docstring.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch

from physgen_ros.inference.hand_refine import HandRefineConfig
from physgen_ros.inference.physics import DEFAULT_TAU
from physgen_ros.models.precision import check_precision

SOLVERS = ("euler", "heun")
GUIDANCE_DECODERS = ("full", "distilled")
SELECTIONS = ("final", "early")


@dataclass(frozen=True)
class GuidanceConfig:
    """Physics guidance (eq. oc_theta_update and the stabilisers)."""

    enabled: bool = True
    lambda_ni: float = 1.0
    lambda_c: float = 1.0
    tau: float = DEFAULT_TAU
    # Untuned starting values (an untrained decoder needs η ~ 3e-3): tune on the trained model.
    beta: float = 0.5
    eta: float = 0.01
    rho: float = 0.1
    start_step: int = 5
    interval: int = 1
    normalize: bool = True
    project_contact: bool = True
    # decode only the box of hand-interior and contact voxels the energy reads: the same
    # energy and gradient (inference/physics.py, models/region_decode.py); False: the paper's
    # full decode. The hand refiner needs the full estimate and turns it off.
    region_decode: bool = True
    # "full": the energy through the VAE decoder (the paper); "distilled": through the Stage A
    # folder's small guidance decoder (train/distill.py), ~3x fewer FLOPs a fresh gradient;
    # the final mesh always comes from the VAE decoder
    decoder: str = "full"
    # best-of-K (module docstring): "final" ranks the final decodes (every seed runs to the
    # end); "early" ranks the first guidance estimate and finishes only the best
    select: str = "final"
    # beyond the paper (module docstring, "Final contact correction"): Polyak steps on the
    # final latent for L_C alone; 0 is the paper's sampler
    final_contact_steps: int = 0
    final_contact_gamma: float = 0.5  # the fraction of the linearised L_C a step removes
    final_contact_max: float = 0.05  # a step's RMS ≤ this × the latent's RMS
    # λ of L_NI over the hand-interior voxels inside the contacts' box (0: L_C alone)
    final_contact_lambda_ni: float = 0.0

    def __post_init__(self) -> None:
        if self.select not in SELECTIONS:
            raise ValueError(f"guidance select must be one of {SELECTIONS}, got {self.select!r}")
        if self.decoder not in GUIDANCE_DECODERS:
            raise ValueError(f"guidance decoder must be one of {GUIDANCE_DECODERS}, "
                             f"got {self.decoder!r}")
        if not 0.0 <= self.beta < 1.0:
            raise ValueError(f"guidance beta must be in [0, 1), got {self.beta}")
        if self.eta < 0 or self.rho < 0 or self.start_step < 0:
            raise ValueError("guidance eta, rho and start_step must be ≥ 0")
        if self.interval < 1:
            raise ValueError(f"guidance interval must be ≥ 1, got {self.interval}")
        if min(self.final_contact_steps, self.final_contact_gamma, self.final_contact_max,
               self.final_contact_lambda_ni) < 0:
            raise ValueError("guidance final_contact_steps, _gamma, _max and _lambda_ni must "
                             "be ≥ 0")


@dataclass(frozen=True)
class SamplerConfig:
    """Euler sampler settings (TRELLIS defaults: 25 steps, s = 3, CFG 5 in [0.5, 1])."""

    steps: int = 25
    time_shift: float = 3.0
    cfg_strength: float = 5.0
    cfg_interval: tuple[float, float] = (0.5, 1.0)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    refine: HandRefineConfig = field(default_factory=HandRefineConfig)
    precision: str = "auto"
    solver: str = "euler"  # "heun": second order, two transformer calls a step (docstring)

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps must be ≥ 1, got {self.steps}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.time_shift <= 0:
            raise ValueError(f"time_shift must be > 0, got {self.time_shift}")
        check_precision(self.precision)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> SamplerConfig:
        """Inverse of :meth:`to_dict` (missing keys keep their defaults, unknown ones raise)."""
        d = dict(d)
        if isinstance(d.get("guidance"), dict):
            d["guidance"] = GuidanceConfig(**d["guidance"])
        if isinstance(d.get("refine"), dict):
            d["refine"] = HandRefineConfig(**d["refine"])
        if "cfg_interval" in d:
            d["cfg_interval"] = tuple(d["cfg_interval"])
        return cls(**d)


def seed_noise(seed: int, shape: tuple[int, ...]) -> torch.Tensor:
    """The initial noise ε ``shape`` = (C, r, r, r) of seed ``seed`` (also reflow's pairs)."""
    return torch.randn((1, *shape), generator=torch.Generator().manual_seed(int(seed)))[0]


def time_grid(steps: int, shift: float) -> torch.Tensor:
    """``steps + 1`` times from 1 to 0 with the warp t' = s t / (1 + (s − 1) t)."""
    t = torch.linspace(1.0, 0.0, steps + 1, dtype=torch.float64)
    return shift * t / (1.0 + (shift - 1.0) * t)
