"""Tests of so3pose.nn.baseline: the eval path of EdgeConv against the layer as written."""

import pytest
import torch
import torch.nn.functional as F

from so3pose.nn.baseline import EdgeConv, PointEncoderBaseline
from so3pose.nn.knn import gather_neighbors, knn_indices


def _as_written(conv: EdgeConv, f, idx, g=None):
    """``max_j LeakyReLU(BN(W [f_j - f_i; f_i; g_i]))`` with BN on every edge (running stats)."""
    nbr = gather_neighbors(f, idx)  # (B, c, N, k)
    ctr = f.unsqueeze(-1).expand_as(nbr)
    parts = [nbr - ctr, ctr]
    if g is not None:
        parts.append(g.unsqueeze(-1).expand(*g.shape, idx.shape[-1]))
    edge = torch.einsum("oc,bcnk->bonk", conv.weight, torch.cat(parts, 1))
    return F.leaky_relu(conv.bn(edge), conv.negative_slope).amax(-1)


def _random_bn(conv: EdgeConv, seed: int) -> None:
    """Running statistics and affine parameters with scales of both signs."""
    gen = torch.Generator().manual_seed(seed)
    bn = conv.bn
    bn.running_mean.copy_(torch.randn(bn.num_features, generator=gen))
    bn.running_var.copy_(torch.rand(bn.num_features, generator=gen) + 0.3)
    bn.weight.data.copy_(torch.randn(bn.num_features, generator=gen))
    bn.bias.data.copy_(torch.randn(bn.num_features, generator=gen))
    assert (bn.weight < 0).any() and (bn.weight > 0).any()


@pytest.mark.parametrize("c_center", [0, 3])
def test_eval_path_equals_the_layer_as_written(c_center):
    torch.manual_seed(0)
    conv = EdgeConv(4, 9, c_center).double()
    _random_bn(conv, 1)
    conv.eval()
    f, g = torch.randn(2, 4, 50, dtype=torch.float64), torch.randn(2, 3, 50, dtype=torch.float64)
    idx = knn_indices(torch.randn(2, 50, 3), 8)
    g = g if c_center else None
    torch.testing.assert_close(conv(f, idx, g), _as_written(conv, f, idx, g), rtol=0, atol=1e-12)
    conv.train()  # batch statistics: the edges themselves are normalised
    out = conv(f, idx, g)
    assert out.shape == (2, 9, 50) and torch.isfinite(out).all()


def test_eval_path_fails_when_a_negative_scale_takes_the_max(monkeypatch):
    """The test above tells the shortcut from a wrong one: BN after the max, sign ignored."""
    torch.manual_seed(0)
    conv = EdgeConv(4, 9).double()
    _random_bn(conv, 2)
    conv.eval()
    f, idx = torch.randn(1, 4, 40, dtype=torch.float64), knn_indices(torch.randn(1, 40, 3), 8)
    ref = _as_written(conv, f, idx)

    def broken(self, f, idx, g=None):
        c = self.c_in
        w_nbr, w_ctr = self.weight[:, :c], self.weight[:, c : 2 * c] - self.weight[:, :c]
        e = gather_neighbors(w_nbr @ f, idx).amax(-1) + w_ctr @ f
        return F.leaky_relu(self.bn(e.unsqueeze(-1)).squeeze(-1), self.negative_slope)

    monkeypatch.setattr(EdgeConv, "forward", broken)
    assert (conv(f, idx) - ref).abs().max() > 1e-2


def test_encoder_in_eval_mode_float32_close_to_the_layers_as_written():
    torch.manual_seed(0)
    enc = PointEncoderBaseline(k=8, channels=(4, 8))
    for i, stage in enumerate(enc.stages):
        _random_bn(stage, 10 + i)
    enc.eval()
    pts = torch.randn(2, 64, 3) * 0.05
    nrm = F.normalize(torch.randn(2, 64, 3), dim=-1)
    got = enc(pts, nrm)
    fast = EdgeConv.forward
    try:
        EdgeConv.forward = lambda self, f, idx, g=None: _as_written(self, f, idx, g)
        ref = enc(pts, nrm)
    finally:
        EdgeConv.forward = fast
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
