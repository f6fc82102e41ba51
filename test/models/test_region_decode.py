"""Decoding a box of the VAE's output equals the full decode there (models/region_decode.py)."""

import pytest
import torch

from physgen_ros.models.region_decode import Box, bounding_box, decode_boxes, trunk_box
from physgen_ros.models.vae import StructureVAE, vae_small, vae_tiny


def _random_vae(cfg, seed=0):
    """Every weight random: the zero-initialised second convs would hide a wrong margin."""
    torch.manual_seed(seed)
    vae = StructureVAE(cfg).eval()
    with torch.no_grad():
        for p in vae.parameters():
            p.normal_(0.0, 0.2)
    return vae


BOXES = [
    Box((0, 0, 0), (64, 64, 64)),  # the whole grid
    Box((10, 20, 30), (40, 33, 64)),  # touches the far x face
    Box((0, 5, 7), (9, 64, 12)),  # thin, touches two faces
    Box((31, 31, 31), (32, 32, 32)),  # one voxel in the middle
    Box((17, 3, 45), (18, 60, 46)),  # odd bounds at every level
]


@pytest.mark.parametrize("preset", [vae_tiny, vae_small])
def test_each_box_equals_the_full_decode_there(preset):
    vae = _random_vae(preset())
    g = torch.Generator().manual_seed(1)
    z = torch.randn(2, vae.cfg.latent_channels, 16, 16, 16, generator=g)
    with torch.no_grad():
        full = vae.decode(z)
        crops = decode_boxes(vae.decoder, z, BOXES[:2], 64)
        for i, (box, crop) in enumerate(zip(BOXES[:2], crops, strict=True)):
            ref = full[(slice(i, i + 1), slice(None), *box.slices)]
            torch.testing.assert_close(crop, ref, rtol=0, atol=1e-5 * float(ref.abs().max()))
        for box in BOXES:
            crop = decode_boxes(vae.decoder, z[1:], [box], 64)[0]
            ref = full[(slice(1, 2), slice(None), *box.slices)]
            assert crop.shape == ref.shape
            torch.testing.assert_close(crop, ref, rtol=0, atol=1e-5 * float(ref.abs().max()))


def test_a_margin_one_voxel_short_is_wrong():
    """The margins are needed: shrinking the trunk crop by one cell changes the box's values."""
    vae = _random_vae(vae_tiny())
    z = torch.randn(1, 8, 16, 16, 16, generator=torch.Generator().manual_seed(2))
    box = Box((30, 30, 30), (34, 34, 34))
    need = trunk_box(vae.decoder, box, 64)
    # the decoded box's dependence on the trunk reaches the crop's faces: perturbing the trunk
    # output just inside the crop changes the box, just outside it does not
    from physgen_ros.models.region_decode import _split

    trunk, head = _split(vae.decoder)
    with torch.no_grad():
        h = trunk(z)

        def run(hh):
            x = hh
            for op in head:
                x = op(x)
            return x[(slice(None), slice(None), *box.slices)]

        base = run(h)
        inside, outside = h.clone(), h.clone()
        inside[..., need.lo[0], 8, 8] += 10.0
        outside[..., need.lo[0] - 1, 8, 8] += 10.0
        assert not torch.allclose(run(inside), base)
        torch.testing.assert_close(run(outside), base, rtol=0, atol=0)


def test_gradient_through_a_box_equals_the_full_decodes():
    vae = _random_vae(vae_tiny()).requires_grad_(False)
    z = torch.randn(1, 8, 16, 16, 16, generator=torch.Generator().manual_seed(3))
    box = Box((12, 20, 8), (40, 44, 30))
    weight = torch.randn(1, 1, 28, 24, 22, generator=torch.Generator().manual_seed(4))
    a = z.clone().requires_grad_(True)
    (decode_boxes(vae.decoder, a, [box], 64)[0] * weight).sum().backward()
    b = z.clone().requires_grad_(True)
    (vae.decode(b)[(slice(None), slice(None), *box.slices)] * weight).sum().backward()
    torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-5 * float(b.grad.abs().max()))


def test_boxes_and_bounding_box():
    m = torch.zeros(8, 8, 8, dtype=torch.bool)
    assert bounding_box(m) is None
    m[2, 3, 4] = m[5, 1, 6] = True
    box = bounding_box(m)
    assert box == Box((2, 1, 4), (6, 4, 7)) and box.volume == 4 * 3 * 3
    assert box.dilate(3, 8) == Box((0, 0, 1), (8, 7, 8))
    assert Box((3, 4, 5), (7, 8, 9)).coarsen() == Box((1, 2, 2), (4, 4, 5))
    assert Box((1, 2, 2), (4, 4, 5)).refine() == Box((2, 4, 4), (8, 8, 10))
    with pytest.raises(ValueError, match="empty box"):
        Box((1, 1, 1), (1, 2, 2))
    with pytest.raises(ValueError, match="batch"):
        decode_boxes(_random_vae(vae_tiny()).decoder, torch.zeros(2, 8, 16, 16, 16), [None], 64)
