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


def test_region_decoded_terms_equal_the_full_decodes_with_their_gradients():
    """L_NI and L_C read the decoded SDF only inside the hand and at contacts: the box decode
    gives the paper's full-decode values and gradients; a sample with neither gives zeros."""
    import numpy as np

    from physgen_ros.geometry.grid import voxel_centers
    from physgen_ros.inference.physics import decoded_physics_terms
    from physgen_ros.models.vae import StructureVAE, vae_tiny

    torch.manual_seed(0)
    vae = StructureVAE(vae_tiny()).eval().requires_grad_(False)
    with torch.no_grad():
        for p in vae.parameters():
            p.normal_(0.0, 0.2)
        vae.decoder.out.bias -= vae.decode(torch.zeros(1, 8, 16, 16, 16)).median()  # signs
    pts = torch.from_numpy(voxel_centers(64).astype(np.float32))
    hand = torch.stack([
        torch.linalg.norm(pts - torch.tensor([0.4, -0.2, 0.1]), dim=-1) - 0.3,
        torch.linalg.norm(pts - torch.tensor([0.0, 0.0, 0.0]), dim=-1) + 0.1,  # no interior
    ])[:, None]
    contacts = torch.zeros(2, 1, 64, 64, 64)
    contacts[0, 0, 40, 12:15, 30] = 1  # outside the hand's box: it must grow to hold them
    z = torch.randn(2, 8, 16, 16, 16, generator=torch.Generator().manual_seed(5))
    out = {}
    for region in (True, False):
        x = z.clone().requires_grad_(True)
        ni, c = decoded_physics_terms(vae.decoder, x, hand, contacts, 0.1, region=region)
        (3.0 * ni + c).sum().backward()
        out[region] = (ni.detach(), c.detach(), x.grad)
    for a, b in zip(out[True], out[False], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert float(out[True][0][0]) > 0 and float(out[True][1][0]) > 0
    assert float(out[True][0][1]) == 0 and float(out[True][1][1]) == 0
    assert float(out[True][2][1].abs().max()) == 0


def test_contact_terms_on_the_contacts_box_equal_the_full_decodes():
    """The final contact correction's L_C (contact voxels' box only) is the full decode's,
    with its gradient; a sample without contacts gives zero."""
    from physgen_ros.inference.physics import (
        contact_loss_per_sample,
        decoded_contact_terms,
        ni_loss_per_sample,
    )
    from physgen_ros.models.vae import StructureVAE, vae_tiny

    torch.manual_seed(1)
    vae = StructureVAE(vae_tiny()).eval().requires_grad_(False)
    with torch.no_grad():
        for p in vae.parameters():
            p.normal_(0.0, 0.2)
    contacts = torch.zeros(2, 1, 64, 64, 64)
    contacts[0, 0, 40, 12:15, 30] = 1
    contacts[0, 0, 5, 50, 60] = 1  # a second, far contact: one box holds both
    pts = torch.from_numpy(voxel_centers(64).astype(np.float32))
    hand = (torch.linalg.norm(pts - torch.tensor([0.2, -0.2, 0.2]), dim=-1) - 0.5)[None, None]
    hand = hand.expand(2, -1, -1, -1, -1)
    z = torch.randn(2, 8, 16, 16, 16, generator=torch.Generator().manual_seed(6))
    x_box, x_full = z.clone().requires_grad_(True), z.clone().requires_grad_(True)
    l_c, l_ni = decoded_contact_terms(vae.decoder, x_box, contacts, hand, 0.1)
    full = vae.decoder(x_full)
    full_c = contact_loss_per_sample(full, contacts)
    (l_c + 3.0 * l_ni).sum().backward()
    # L_NI on the box: the hand-interior voxels of the contacts' bounding box, by hand
    lo, hi = (5, 12, 30), (41, 51, 61)
    crop = (slice(None), slice(None), *(slice(a, b) for a, b in zip(lo, hi, strict=True)))
    full_ni = ni_loss_per_sample(full[crop], hand[crop], 0.1)
    (full_c + 3.0 * full_ni * torch.tensor([1.0, 0.0])).sum().backward()
    torch.testing.assert_close(l_c.detach(), full_c.detach(), rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(l_ni.detach()[0], full_ni.detach()[0], rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(x_box.grad, x_full.grad, rtol=1e-4, atol=1e-6)
    assert float(l_c[0].detach()) > 0 and float(l_ni[0].detach()) > 0
    assert float(l_c[1].detach()) == 0 and float(l_ni[1].detach()) == 0
