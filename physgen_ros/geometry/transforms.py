"""Rigid transforms: URDF roll-pitch-yaw, homogeneous matrices, their validation, and the
differentiable SE(3) exponential.

Transforms are ``(4, 4)`` float64 matrices ``a_T_b`` mapping points of frame ``b`` into frame
``a`` (``p_a = a_T_b · p_b``), metres and radians; roll-pitch-yaw follows URDF:
``R = Rz(yaw) · Ry(pitch) · Rx(roll)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from physgen_ros.geometry.grid import check_rotation


def rpy_matrix(rpy: Any) -> np.ndarray:
    """Rotation (3, 3) of URDF roll-pitch-yaw [rad]: ``Rz(yaw) · Ry(pitch) · Rx(roll)``."""
    r, p, y = np.asarray(rpy, dtype=np.float64)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def pose_matrix(xyz: Any = (0.0, 0.0, 0.0), rpy: Any = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Homogeneous transform (4, 4) from a translation [m] and URDF roll-pitch-yaw [rad]."""
    t = np.asarray(xyz, dtype=np.float64)
    a = np.asarray(rpy, dtype=np.float64)
    if t.shape != (3,) or a.shape != (3,):
        raise ValueError(f"xyz and rpy must have 3 elements each, got {t.shape} and {a.shape}")
    if not (np.isfinite(t).all() and np.isfinite(a).all()):
        raise ValueError("xyz/rpy contain NaN or infinite values")
    out = np.eye(4)
    out[:3, :3] = rpy_matrix(a)
    out[:3, 3] = t
    return out


def check_transform(matrix: Any, name: str = "transform") -> np.ndarray:
    """Return ``matrix`` as a float64 rigid (4, 4) transform, or raise ``ValueError``."""
    m = np.asarray(
        matrix.detach().cpu() if isinstance(matrix, torch.Tensor) else matrix, dtype=np.float64
    )
    if m.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(
            f"{name} is not homogeneous: its last row must be [0, 0, 0, 1], got {m[3].tolist()}"
        )
    check_rotation(m[:3, :3], f"{name}'s rotation block")
    return m


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Exponential map of twists ``xi = (v, ω)`` ``(..., 6)`` to transforms ``(..., 4, 4)``.

    ``v`` [m] and ``ω`` [rad] in the frame the result left-multiplies. Differentiable, also at
    ``xi = 0`` (Taylor branches), which is where a small root-pose correction is optimised from.
    """
    if xi.shape[-1:] != (6,):
        raise ValueError(f"xi must have shape (..., 6), got {tuple(xi.shape)}")
    v, w = xi[..., :3], xi[..., 3:]
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = theta2 < 1e-8
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(safe2)
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / safe2)
    c = torch.where(small, 1.0 / 6.0 - theta2 / 120.0, (theta - torch.sin(theta)) / (safe2 * theta))
    zero = torch.zeros_like(w[..., 0])
    k = torch.stack(
        [
            torch.stack([zero, -w[..., 2], w[..., 1]], -1),
            torch.stack([w[..., 2], zero, -w[..., 0]], -1),
            torch.stack([-w[..., 1], w[..., 0], zero], -1),
        ],
        -2,
    )  # skew(ω), (..., 3, 3)
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand_as(k)
    kk = k @ k
    rot = eye + a * k + b * kk
    trans = ((eye + b * k + c * kk) @ v[..., None])[..., 0]
    top = torch.cat([rot, trans[..., None]], -1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], -2)
