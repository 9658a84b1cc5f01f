"""The scalar EdgeConv's eval path (max before BN and LeakyReLU) against the layer as written."""

import pytest
import torch
import torch.nn.functional as F

from so3pose.nn.baseline import EdgeConv
from so3pose.nn.knn import gather_neighbors, knn_indices


def _reference(conv: EdgeConv, f, idx, g):
    """``max_j LeakyReLU(BN(W [f_j - f_i; f_i; g_i]))`` with the edge features formed in full."""
    b, _, n = f.shape
    k = idx.shape[-1]
    f_j = gather_neighbors(f, idx)  # (B, c_in, N, k)
    f_i = f.unsqueeze(-1).expand(-1, -1, -1, k)
    parts = [f_j - f_i, f_i] + ([g.unsqueeze(-1).expand(-1, -1, -1, k)] if g is not None else [])
    edge = torch.einsum("oc,bcnk->bonk", conv.weight, torch.cat(parts, dim=1))
    return F.leaky_relu(conv.bn(edge), conv.negative_slope).amax(dim=-1)


def _layer(c_center: int, dtype=torch.float64) -> EdgeConv:
    torch.manual_seed(0)
    conv = EdgeConv(6, 12, c_center).to(dtype)
    with torch.no_grad():  # statistics and a BN weight of either sign: both branches taken
        conv.bn.weight.uniform_(-1.0, 1.0)
        conv.bn.bias.uniform_(-0.5, 0.5)
        conv.bn.running_mean.uniform_(-0.5, 0.5)
        conv.bn.running_var.uniform_(0.2, 2.0)
    assert (conv.bn.weight < 0).any() and (conv.bn.weight > 0).any()
    return conv.eval()


def _inputs(c_center: int, dtype=torch.float64):
    torch.manual_seed(1)
    pts = torch.randn(3, 40, 3, dtype=dtype)
    f = torch.randn(3, 6, 40, dtype=dtype)
    g = torch.randn(3, c_center, 40, dtype=dtype) if c_center else None
    return f, knn_indices(pts, 8), g


@pytest.mark.parametrize("c_center", [0, 3])
def test_eval_path_equals_the_layer_as_written(c_center: int) -> None:
    conv = _layer(c_center)
    f, idx, g = _inputs(c_center)
    with torch.no_grad():
        torch.testing.assert_close(conv(f, idx, g), _reference(conv, f, idx, g),
                                   rtol=1e-12, atol=1e-12)  # fmt: skip


def test_float32_agrees_to_rounding() -> None:
    conv = _layer(3, torch.float32)
    f, idx, g = _inputs(3, torch.float32)
    with torch.no_grad():
        torch.testing.assert_close(conv(f, idx, g), _reference(conv, f, idx, g),
                                   rtol=1e-5, atol=1e-5)  # fmt: skip


def test_a_max_only_eval_path_fails(monkeypatch) -> None:
    """The check catches the wrong rule for channels whose BN weight is negative."""
    conv = _layer(3)
    f, idx, g = _inputs(3)
    ref = _reference(conv, f, idx, g)

    def max_only(self, nbr, ctr):
        bn = self.bn
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        shift = bn.bias - bn.running_mean * scale
        pooled = nbr.amax(dim=-1) + ctr
        return F.leaky_relu(pooled * scale[None, :, None] + shift[None, :, None], 0.2)

    monkeypatch.setattr(EdgeConv, "_pooled_eval", max_only)
    with torch.no_grad():
        assert not torch.allclose(conv(f, idx, g), ref, atol=1e-6)


def test_training_mode_uses_batch_statistics() -> None:
    conv = _layer(0).train()
    f, idx, _ = _inputs(0)
    out = conv(f, idx)
    with torch.no_grad():
        torch.testing.assert_close(out, _reference(conv, f, idx, None))  # BN in training mode
    out.sum().backward()
    assert conv.weight.grad is not None and torch.isfinite(conv.weight.grad).all()
