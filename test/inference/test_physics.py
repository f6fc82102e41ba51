"""Physics terms against closed forms: interpenetration and contact."""

import numpy as np
import pytest
import torch

from physgen_ros.geometry.grid import voxel_centers
from physgen_ros.inference.physics import (
    contact_loss_per_sample,
    ni_loss_per_sample,
    saturate,
    time_weighted_mean,
)

R = 32
PTS = torch.from_numpy(voxel_centers(R).astype(np.float32))


def ball(center, radius):
    return (torch.linalg.norm(PTS - torch.tensor(center), dim=-1) - radius)[None, None]


def test_saturation():
    s = torch.tensor([-1.0, 0.0, 0.05, 10.0])
    out = saturate(s, 0.1)
    assert out[0] == 0 and out[1] == 0 and out[3] == pytest.approx(0.1)
    assert out[2] == pytest.approx(0.1 * np.tanh(0.5))


def test_object_inside_the_hand_is_penalised_outside_is_not():
    hand = ball([0.0, 0.0, 0.0], 0.3)
    inside = ball([0.0, 0.0, 0.0], 0.6)  # the object swallows the hand
    apart = ball([0.7, 0.0, 0.0], 0.2)  # far from the hand
    loss = ni_loss_per_sample(torch.cat([inside, apart]), torch.cat([hand, hand]))
    assert loss[0] > 0 and loss[1] == 0
    # closed form: the mean over hand voxels of τ tanh((0.6 − |x|)/τ)
    h = hand[0, 0] < 0
    depth = 0.6 - torch.linalg.norm(PTS[h], dim=-1)
    assert loss[0] == pytest.approx(float((0.1 * torch.tanh(depth / 0.1)).mean()), rel=1e-5)


def test_surface_through_every_contact_gives_zero_contact_loss():
    obj = torch.zeros(1, 1, R, R, R) + 0.0  # |S| = 0 everywhere on the contacts below
    plane = PTS[..., 0][None, None] - PTS[0, 0, 5, 0]  # plane x = centre of column 5
    contacts = torch.zeros(1, 1, R, R, R)
    contacts[0, 0, 3, 7, 5] = contacts[0, 0, 20, 11, 5] = 1
    assert contact_loss_per_sample(plane, contacts)[0] == pytest.approx(0.0, abs=1e-7)
    # moving the plane by d gives a residual of exactly d
    assert contact_loss_per_sample(plane + 0.04, contacts)[0] == pytest.approx(0.04)
    # no contacts: zero, not NaN
    assert contact_loss_per_sample(obj, torch.zeros_like(obj))[0] == 0


def test_time_weighting_and_shape_checks():
    per = torch.tensor([1.0, 1.0])
    assert time_weighted_mean(per, torch.tensor([1.0, 1.0])) == 0  # pure noise: no weight
    assert time_weighted_mean(per, torch.tensor([0.0, 0.5])) == pytest.approx((1 + 0.25) / 2)
    with pytest.raises(ValueError, match="differ"):
        ni_loss_per_sample(torch.zeros(1, 1, 4, 4, 4), torch.zeros(1, 1, 4, 4, 5))
