"""Hand-pose refinement during guided sampling: a small, bounded rigid offset of the hand.

Beyond the paper. Its main real-world error source is hand–eye calibration: the posed hand
(from joints and ``camera_T_root``) sits a few millimetres off the hand in the image, so the
physics energy pushes the object away from where the fingers really are. Here the hand gets
a rigid offset δ = (t, ω), optimised with the same energy as the latent guidance, on the same
decoded clean estimate Ŝ_o, and bounded (‖t‖ ≤ ``max_translation_m``, ‖ω‖ ≤
``max_rotation_rad``) so it can absorb calibration error but not invent a different grasp.

Choices (where "optimise a small SE(3) offset" is vague):

- The offset moves the hand about the grid centre c, axes of the camera: x' = R(ω)(x − c) + c
  + t. In normalised grid coordinates (the grid is camera-aligned) that is y = R u + t/s, so
  it acts on the grid directly; :meth:`HandPoseRefiner.correction` gives the camera-frame
  transform T with camera_T_root' = T · camera_T_root.
- Energy, differentiable in δ: Ŝ_o sampled (trilinear) at the hand's interior voxel centres
  and at the contact points, both moved by δ:
  E(δ) = λ_NI · mean_j ψ_τ(−Ŝ_o(R h_j + t)) + λ_C · mean_i |Ŝ_o(R p_i + t)|.
  The first term is L_NI with the hand mask carried along rigidly (the mask itself has no
  gradient in δ); the second is L_C on the points rather than their voxels.
- Update: a normalised-gradient step (translation and rotation separately, sizes decaying
  linearly to 20 % over the guided steps) with backtracking: a step that raises E on the
  current estimate is not taken and halves the step sizes. Then the bounds are applied.
- The latent guidance uses the moved hand from the next guided step on: S_h'(y) =
  S_h(R⁻¹(y − t)) (trilinear resampling of the posed SDF, a rigid motion keeps distances) and
  the moved contacts re-voxelised.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.transforms import se3_exp
from physgen_ros.inference.physics import DEFAULT_TAU, saturate


@dataclass(frozen=True)
class HandRefineConfig:
    """Bounds and step sizes of the hand offset (metres, radians)."""

    enabled: bool = False
    max_translation_m: float = 0.01
    max_rotation_rad: float = 0.05
    translation_step_m: float = 0.001
    rotation_step_rad: float = 0.005

    def __post_init__(self) -> None:
        values = (
            self.max_translation_m,
            self.max_rotation_rad,
            self.translation_step_m,
            self.rotation_step_rad,
        )
        if min(values) < 0 or not all(np.isfinite(values)):
            raise ValueError(f"hand refinement bounds and steps must be finite and ≥ 0: {values}")

    def to_dict(self) -> dict:
        return asdict(self)


def sample_grid(sdf: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Trilinear values of ``(K, 1, R, R, R)`` grids at normalised ``(P, 3)`` (x, y, z) points.

    Cell-centred voxels on Ω = [−1, 1]³ are ``align_corners=False``; outside Ω the border value.
    Returns ``(K, P)``.
    """
    k = sdf.shape[0]
    grid = points.to(sdf.dtype).reshape(1, 1, 1, -1, 3).expand(k, -1, -1, -1, -1)
    out = F.grid_sample(sdf, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out.reshape(k, -1)


def _rotation(w: torch.Tensor) -> torch.Tensor:
    """SO(3) exponential of ``(3,)`` via the SE(3) one (zero translation)."""
    return se3_exp(torch.cat([torch.zeros_like(w), w]))[:3, :3]


class HandPoseRefiner:
    """State of one observation's hand offset during :func:`physgen_ros.inference.sampler.sample`.

    Parameters
    ----------
    hand_sdf : (1, 1, R, R, R) tensor
        The posed hand SDF S_h on the sampling grid (normalised units).
    contacts_m : (M, 3) array_like
        Camera-frame contact points [m] (M may be 0).
    placement : GridPlacement
        The sampling grid.
    cfg : HandRefineConfig
    lambda_ni, lambda_c, tau : float
        The guidance energy's weights and saturation (GuidanceConfig).
    """

    def __init__(
        self,
        hand_sdf: torch.Tensor,
        contacts_m: np.ndarray,
        placement: GridPlacement,
        cfg: HandRefineConfig,
        lambda_ni: float = 1.0,
        lambda_c: float = 1.0,
        tau: float = DEFAULT_TAU,
    ) -> None:
        r = placement.resolution
        if tuple(hand_sdf.shape) != (1, 1, r, r, r):
            raise ValueError(f"hand_sdf must be (1, 1, {r}, {r}, {r}), got {tuple(hand_sdf.shape)}")
        self.hand_sdf = hand_sdf.float()
        self.placement, self.cfg = placement, cfg
        self.lambda_ni, self.lambda_c, self.tau = float(lambda_ni), float(lambda_c), float(tau)
        inside = torch.nonzero(self.hand_sdf[0, 0] < 0)  # (P, 3) as (z, y, x)
        h = 2.0 / r
        self.hand_points = (inside.flip(1).double() + 0.5) * h - 1.0  # normalised (x, y, z)
        pts = np.asarray(contacts_m, dtype=np.float64).reshape(-1, 3)
        all_points = torch.from_numpy(np.asarray(placement.metric_to_normalized(pts)))
        self.all_contact_points = all_points.reshape(-1, 3)
        # contacts outside Ω would only see the border value: they do not steer the offset
        self.contact_points = self.all_contact_points[
            (self.all_contact_points.abs() <= 1.0).all(dim=1)
        ]
        s = placement.half_extent
        self.max_t, self.step_t = cfg.max_translation_m / s, cfg.translation_step_m / s
        self.max_r, self.step_r = cfg.max_rotation_rad, cfg.rotation_step_rad
        self.xi = torch.zeros(6, dtype=torch.float64)  # (t [normalised], ω [rad])
        self.energy_start: float | None = None
        self.energy_last: float | None = None
        self.updates = self.rejected = 0
        self._centres: torch.Tensor | None = None

    # ------------------------------------------------------------------ energy
    def _moved(self, points: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
        return points @ _rotation(xi[3:]).T + xi[:3]

    def energy(self, object_sdf: torch.Tensor, xi: torch.Tensor | None = None) -> torch.Tensor:
        """E(δ), the mean over the K samples of ``object_sdf`` ``(K, 1, R, R, R)``."""
        xi = self.xi if xi is None else xi
        e = object_sdf.new_zeros((), dtype=torch.float64)
        if len(self.hand_points) and self.lambda_ni > 0:
            s = sample_grid(object_sdf.double(), self._moved(self.hand_points, xi))
            e = e + self.lambda_ni * saturate(-s, self.tau).mean()
        if len(self.contact_points) and self.lambda_c > 0:
            s = sample_grid(object_sdf.double(), self._moved(self.contact_points, xi))
            e = e + self.lambda_c * s.abs().mean()
        return e

    # ------------------------------------------------------------------ update
    def _bounded(self, xi: torch.Tensor) -> torch.Tensor:
        t, w = xi[:3], xi[3:]
        t = t * torch.clamp(self.max_t / t.norm().clamp(min=1e-12), max=1.0)
        w = w * torch.clamp(self.max_r / w.norm().clamp(min=1e-12), max=1.0)
        return torch.cat([t, w])

    def step(self, object_sdf: torch.Tensor, progress: float) -> None:
        """One update of δ on the decoded estimate ``object_sdf`` (``progress`` ∈ [0, 1])."""
        if not self.cfg.enabled:
            return
        sdf = object_sdf.detach()
        xi = self.xi.clone().requires_grad_(True)
        with torch.enable_grad():
            e0 = self.energy(sdf, xi)
            e0.backward()
        g = xi.grad
        e0 = float(e0.detach())
        if self.energy_start is None:
            self.energy_start = e0
        decay = 1.0 - 0.8 * min(max(progress, 0.0), 1.0)
        d = torch.zeros(6, dtype=torch.float64)
        for sl, size in ((slice(0, 3), self.step_t), (slice(3, 6), self.step_r)):
            n = g[sl].norm()
            if n > 0:
                d[sl] = -size * decay * g[sl] / n
        candidate = self._bounded(self.xi + d)
        e1 = float(self.energy(sdf, candidate))
        if e1 <= e0:
            self.xi, self.energy_last = candidate, e1
            self.updates += 1
        else:  # backtrack: keep δ, halve the steps
            self.step_t, self.step_r = self.step_t / 2, self.step_r / 2
            self.energy_last = e0
            self.rejected += 1

    # ------------------------------------------------------------------ results
    def hand_sdf_moved(self) -> torch.Tensor:
        """S_h'(y) = S_h(R⁻¹(y − t)) on the grid, ``(1, 1, R, R, R)`` float32."""
        if not torch.any(self.xi != 0):
            return self.hand_sdf
        r = self.placement.resolution
        if self._centres is None:  # voxel centres (x, y, z), once per refiner
            c = (torch.arange(r, dtype=torch.float64) + 0.5) * (2.0 / r) - 1.0
            z, y, x = torch.meshgrid(c, c, c, indexing="ij")
            self._centres = torch.stack([x, y, z], -1).reshape(-1, 3)
        rot = _rotation(self.xi[3:])
        src = (self._centres - self.xi[:3]) @ rot  # R⁻¹(y − t), row vectors
        return sample_grid(self.hand_sdf, src.float()).reshape(1, 1, r, r, r)

    def contact_grid(self, like: torch.Tensor) -> torch.Tensor:
        """The contact occupancy C of the moved contacts, shaped and typed as ``like``
        ``(1, 1, R, R, R)`` (voxels as ``touch.contacts.contact_voxels``; ``like`` itself when
        nothing moved or there are no contacts)."""
        if not len(self.contact_points) or not torch.any(self.xi != 0):
            return like
        r = self.placement.resolution
        u = self._moved(self.contact_points, self.xi)
        idx = torch.floor((u + 1.0) * (r / 2.0)).long()  # (M, 3) as (x, y, z)
        idx = idx[((idx >= 0) & (idx < r)).all(dim=1)]
        out = torch.zeros_like(like)
        out[0, 0, idx[:, 2], idx[:, 1], idx[:, 0]] = 1.0
        return out

    def contacts_moved_m(self) -> np.ndarray:
        """The contact points moved by δ, camera frame [m], ``(M, 3)``."""
        moved = self._moved(self.all_contact_points, self.xi).numpy()
        return np.asarray(self.placement.normalized_to_metric(moved)).reshape(-1, 3)

    def correction(self) -> np.ndarray:
        """(4, 4) camera-frame T with camera_T_root' = T · camera_T_root."""
        rot = _rotation(self.xi[3:]).numpy()
        c = np.asarray(self.placement.center)
        out = np.eye(4)
        out[:3, :3] = rot
        out[:3, 3] = c - rot @ c + self.placement.half_extent * self.xi[:3].numpy()
        return out

    def report(self) -> dict:
        """What the refinement did, for the Reconstruction and pose.json."""
        t_m = (self.xi[:3] * self.placement.half_extent).numpy()
        w = self.xi[3:].numpy()
        return {
            "enabled": self.cfg.enabled,
            "translation_m": t_m.tolist(),
            "translation_mm": float(np.linalg.norm(t_m) * 1e3),
            "rotation_rad": w.tolist(),
            "rotation_deg": float(np.degrees(np.linalg.norm(w))),
            "about": "grid centre, camera axes",
            "energy_start": self.energy_start,
            "energy_end": self.energy_last,
            "updates": self.updates,
            "rejected": self.rejected,
            "bounds": {
                "translation_m": self.cfg.max_translation_m,
                "rotation_rad": self.cfg.max_rotation_rad,
            },
        }
