"""Tests of so3pose.nn.compiled: the fused VN edge block against the eager layer, compiled."""

import shutil
import warnings

import pytest
import torch

from so3pose.geometry.rotations import random_rotmat_torch
from so3pose.nn import compiled
from so3pose.nn.knn import knn_indices
from so3pose.nn.vn_encoder import VNEdgeConv, VNPointEncoder

needs_compiler = pytest.mark.skipif(
    shutil.which("g++") is None and shutil.which("c++") is None,
    reason="torch.compile (Inductor) needs a C++ compiler",
)


def _random_statistics(module: torch.nn.Module, seed: int = 0) -> None:
    """Running statistics and affine parameters of every BatchNorm1d, scales of both signs."""
    gen = torch.Generator().manual_seed(seed)
    for bn in module.modules():
        if isinstance(bn, torch.nn.BatchNorm1d):
            c = bn.num_features
            bn.running_mean.copy_(torch.rand(c, generator=gen) + 0.2)
            bn.running_var.copy_(torch.rand(c, generator=gen) + 0.3)
            bn.weight.data.copy_(torch.randn(c, generator=gen))
            bn.bias.data.copy_(torch.randn(c, generator=gen))


def _edges_inputs(conv: VNEdgeConv, m: int = 30):
    f = torch.randn(2, conv.c_in, 3, 40, dtype=torch.float64)
    idx = knn_indices(torch.randn(2, 40, 3), 6)[:, :m]
    c_all = conv.linear.weight.shape[0] + conv.direction.weight.shape[0]
    nbr = torch.randn(2, c_all, 3, 40, dtype=torch.float64)
    ctr = torch.randn(2, c_all, 3, m, dtype=torch.float64)
    return f, nbr, ctr, idx


@pytest.mark.parametrize("share_direction", [False, True])
def test_fused_block_equals_the_eager_layer(share_direction):
    torch.manual_seed(0)
    conv = VNEdgeConv(3, 5, share_direction=share_direction).double()
    _random_statistics(conv)
    conv.eval()
    _, nbr, ctr, idx = _edges_inputs(conv)
    bn = conv.bn.bn
    args = (conv.c_out, bn.running_mean, bn.running_var, bn.weight, bn.bias, bn.eps)
    got = compiled.vn_edges_eval(nbr, ctr, idx, *args, conv.negative_slope)
    torch.testing.assert_close(got, conv._edges(nbr, ctr, idx), rtol=1e-12, atol=1e-12)
    # the comparison can fail: the same block with the leak dropped does not pass
    broken = compiled.vn_edges_eval(nbr, ctr, idx, *args, 0.0)
    assert (broken - conv._edges(nbr, ctr, idx)).abs().max() > 1e-3


@needs_compiler
def test_compiled_encoder_equals_eager_and_is_equivariant():
    """float64: the compiled encoder gives the eager values and stays SO(3)-equivariant."""
    torch.manual_seed(1)
    enc = VNPointEncoder(k=6, channels=(4, 8)).double()
    _random_statistics(enc, 2)
    enc.eval()
    pts = torch.randn(2, 48, 3, dtype=torch.float64) * 0.05
    nrm = torch.nn.functional.normalize(torch.randn(2, 48, 3, dtype=torch.float64), dim=-1)
    with torch.inference_mode():
        eager = enc(pts, nrm)
        assert compiled.compile_edge_convs(enc) == 2
        got = enc(pts, nrm)
        R = random_rotmat_torch(1, dtype=torch.float64)[0]
        turned = enc(pts @ R.T, nrm @ R.T)
    assert not compiled._STATE["failed"]
    torch.testing.assert_close(got, eager, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(turned, torch.einsum("ij,bcjn->bcin", R, got), rtol=0, atol=1e-10)
    enc.train()  # training passes never use the kernel: gradients flow as before
    enc(pts, nrm).sum().backward()


def test_a_failing_compiler_falls_back_to_eager_with_one_warning(monkeypatch):
    torch.manual_seed(2)
    enc = VNPointEncoder(k=6, channels=(4,)).double().eval()
    pts = torch.randn(1, 30, 3, dtype=torch.float64)
    nrm = torch.nn.functional.normalize(torch.randn(1, 30, 3, dtype=torch.float64), dim=-1)
    eager = enc(pts, nrm)

    def no_compiler(*args):
        raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found\nmore lines")

    monkeypatch.setitem(compiled._STATE, "kernel", no_compiler)
    monkeypatch.setitem(compiled._STATE, "failed", False)
    compiled.compile_edge_convs(enc)
    with pytest.warns(UserWarning, match="--compile: torch.compile failed .*C\\+\\+ compiler"):
        first = enc(pts, nrm)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        second = enc(pts, nrm)
    torch.testing.assert_close(first, eager, rtol=0, atol=0)
    torch.testing.assert_close(second, eager, rtol=0, atol=0)
