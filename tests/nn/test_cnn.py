"""Tests for the PSPNet-style RGB encoder and the pixel gather."""

import pytest
import torch
import torchvision

from so3pose.errors import So3poseError
from so3pose.nn.cnn import IMAGENET_MEAN, IMAGENET_STD, RGBEncoder, gather_pixels


@pytest.mark.parametrize("size", [(64, 80), (61, 77)])
def test_output_full_resolution(size):
    torch.manual_seed(0)
    enc = RGBEncoder("resnet18", out_channels=16, n_stages=2, up_channels=(32, 16, 16))
    out = enc(torch.rand(2, 3, *size))
    assert out.shape == (2, 16, *size)
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("n_stages", [2, 3, 4])
def test_trunk_output_stride_8(n_stages):
    enc = RGBEncoder("resnet18", n_stages=n_stages).eval()
    with torch.no_grad():
        feat = enc.trunk(torch.rand(1, 3, 64, 96))
    assert feat.shape == (1, (64, 128, 256, 512)[n_stages - 1], 8, 12)


def test_resnet34_builds():
    enc = RGBEncoder("resnet34", out_channels=8, n_stages=4, up_channels=(16, 8, 8)).eval()
    with torch.no_grad():
        assert enc(torch.rand(1, 3, 32, 40)).shape == (1, 8, 32, 40)


def test_imagenet_normalisation_inside():
    """A constant image equal to the ImageNet mean normalises to zero before the trunk."""
    enc = RGBEncoder("resnet18", n_stages=2).eval()
    seen = {}
    enc.trunk.register_forward_pre_hook(lambda m, args: seen.setdefault("x", args[0]))
    img = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1).expand(1, 3, 16, 16).clone()
    with torch.no_grad():
        enc(img + torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))
    assert torch.allclose(seen["x"], torch.ones_like(seen["x"]), atol=1e-6)
    # Not part of the state dict (a checkpoint holds learned weights only).
    assert "mean" not in enc.state_dict()


def test_pretrained_never_default(monkeypatch):
    calls = []
    real = torchvision.models.resnet18

    def spy(weights=None):
        calls.append(weights)
        return real(weights=None)

    monkeypatch.setattr(torchvision.models, "resnet18", spy)
    RGBEncoder("resnet18")
    RGBEncoder("resnet18", pretrained=True)
    assert calls == [None, "IMAGENET1K_V1"]


def test_bad_arguments():
    with pytest.raises(So3poseError, match="arch"):
        RGBEncoder("resnet50")
    with pytest.raises(So3poseError, match="n_stages"):
        RGBEncoder(n_stages=1)
    enc = RGBEncoder(n_stages=2)
    with pytest.raises(So3poseError, match="rgb"):
        enc(torch.rand(1, 4, 16, 16))


def test_gather_pixels_matches_loop():
    g = torch.Generator().manual_seed(0)
    feat = torch.randn(2, 5, 6, 7, generator=g)
    pix = torch.randint(0, 6 * 7, (2, 11), generator=g)
    out = gather_pixels(feat, pix)
    assert out.shape == (2, 5, 11)
    for b in range(2):
        for n in range(11):
            v, u = divmod(int(pix[b, n]), 7)  # flat index = v * W + u
            assert torch.equal(out[b, :, n], feat[b, :, v, u])


def test_gather_pixels_out_of_range():
    feat = torch.zeros(1, 2, 3, 4)
    with pytest.raises(So3poseError, match="out of range"):
        gather_pixels(feat, torch.tensor([[12]]))
    with pytest.raises(So3poseError, match="out of range"):
        gather_pixels(feat, torch.tensor([[-1]]))
    with pytest.raises(So3poseError, match="pix_idx"):
        gather_pixels(feat, torch.tensor([1, 2]))


@pytest.mark.parametrize("size", [(64, 80), (60, 84)])
def test_features_at_equals_full_map_then_gather(size):
    """The pixel-only evaluation of the last layers is the full map gathered (eval mode)."""
    torch.manual_seed(0)
    enc = RGBEncoder("resnet18", 16, n_stages=2, psp_channels=32, up_channels=(16, 8, 8))
    enc.train()
    with torch.no_grad():
        for _ in range(2):  # non-trivial running statistics
            enc(torch.rand(2, 3, *size))
    enc.eval().double()
    H, W = size
    rgb = torch.rand(2, 3, H, W, dtype=torch.float64)
    pix = torch.randint(0, H * W, (2, 300))
    pix[0, :4] = torch.tensor([0, W - 1, (H - 1) * W, H * W - 1])  # corners: zero padding
    torch.testing.assert_close(
        enc.features_at(rgb, pix), gather_pixels(enc(rgb), pix), rtol=0, atol=1e-12
    )
    with pytest.raises(So3poseError, match="out of range"):
        enc.features_at(rgb, pix + H * W)
    enc.train()  # batch statistics over all pixels: the full map is used
    torch.manual_seed(1)
    a = enc.features_at(rgb, pix)
    torch.testing.assert_close(a, gather_pixels(enc(rgb), pix))
