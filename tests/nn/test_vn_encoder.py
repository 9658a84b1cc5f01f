"""Tests of the VN point encoder and of the non-equivariant baseline."""

import pytest
import torch

from so3pose.errors import So3poseError
from so3pose.nn.baseline import PointEncoderBaseline
from so3pose.nn.knn import dilated, gather_neighbors, knn_indices
from so3pose.nn.vn_encoder import VNEdgeConv, VNPointEncoder
from so3pose.nn.vn_layers import VNLinearLeakyReLU
from so3pose.testing import assert_equivariant

SPEC = {"points": "vector", "normals": "vector"}


def _cloud(b=2, n=128, seed=0, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    pts = torch.randn(b, n, 3, generator=gen, dtype=dtype) * 0.1
    pts = pts - pts.mean(dim=1, keepdim=True)
    nrm = torch.nn.functional.normalize(torch.randn(b, n, 3, generator=gen, dtype=dtype), dim=-1)
    return pts, nrm


def _warm(enc, pts, nrm):
    enc.train()
    with torch.no_grad():
        for _ in range(2):
            enc(pts.to(torch.float32), nrm.to(torch.float32))


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"use_normals": False, "global_feature": False, "channels": (8, 16)},
        {"share_direction": True, "channels": (8, 8), "k": 8},
        {"channels": (8, 8, 8), "k": 8, "dilations": (1, 2, 4)},
        {"channels": (8, 8), "k": 8, "dilations": (1, 4), "global_pool": "region"},
    ],
)
def test_encoder_equivariant(kwargs):
    torch.manual_seed(0)
    enc = VNPointEncoder(**kwargs)
    pts, nrm = _cloud()
    _warm(enc, pts, nrm)
    inputs = {"points": pts, "normals": nrm if enc.use_normals else None}
    err = assert_equivariant(enc, inputs, in_spec=SPEC, out_spec="vn", rtol=1e-6)
    assert err < 1e-9
    out = enc.double().eval()(pts, inputs["normals"])
    assert out.shape == (2, enc.out_channels, 3, 128)


def test_encoder_out_channels():
    enc = VNPointEncoder(channels=(4, 5, 6), global_channels=7)
    assert enc.out_channels == 22
    assert VNPointEncoder(channels=(4, 5), global_feature=False).out_channels == 9


def test_baseline_fails_the_equivariance_check():
    torch.manual_seed(0)
    enc = PointEncoderBaseline()
    pts, nrm = _cloud()
    _warm(enc, pts, nrm)
    assert enc.out_channels == VNPointEncoder().out_channels
    with pytest.raises(AssertionError, match="relative error"):
        assert_equivariant(enc, {"points": pts, "normals": nrm}, in_spec=SPEC, out_spec="vn")


@pytest.mark.parametrize("width", [3, 1])
def test_baseline_shapes(width):
    enc = PointEncoderBaseline(width=width)
    pts, nrm = _cloud(dtype=torch.float32)
    assert enc(pts, nrm).shape == (2, VNPointEncoder().out_channels, 3, 128)


def test_edge_conv_matches_concatenated_edge_features():
    """The split-weight edge convolution equals the VN block on explicit (f_j - f_i, f_i, g_i)."""
    torch.manual_seed(3)
    conv = VNEdgeConv(3, 5, c_center=2).double().eval()
    ref = VNLinearLeakyReLU(8, 5).double().eval()
    ref.load_state_dict(conv.state_dict())
    f = torch.randn(2, 3, 3, 40, dtype=torch.float64)
    g = torch.randn(2, 2, 3, 40, dtype=torch.float64)
    idx = knn_indices(torch.randn(2, 40, 3), 6)
    fj = gather_neighbors(f, idx)
    fi = f.unsqueeze(-1).expand_as(fj)
    gi = g.unsqueeze(-1).expand(-1, -1, -1, -1, 6)
    expected = ref(torch.cat([fj - fi, fi, gi], dim=1)).mean(dim=-1)
    torch.testing.assert_close(conv(f, idx, g), expected, rtol=1e-12, atol=1e-12)


def test_precomputed_knn_is_used():
    torch.manual_seed(0)
    enc = VNPointEncoder(k=8).double().eval()
    pts, nrm = _cloud()
    idx = knn_indices(pts, 8)
    torch.testing.assert_close(enc(pts, nrm, knn_idx=idx), enc(pts, nrm))
    assert not torch.allclose(enc(pts, nrm, knn_idx=idx[..., :4]), enc(pts, nrm))


def test_dilated_stage_reads_every_dth_neighbour():
    """Stage s of a dilated encoder is the plain stage on columns 0, d, 2d, ... of the graph."""
    torch.manual_seed(0)
    enc = VNPointEncoder(k=4, channels=(6, 6), dilations=(1, 3)).double().eval()
    assert enc.graph_k == 12
    pts, nrm = _cloud()
    idx = knn_indices(pts, 12)
    assert torch.equal(dilated(idx, 4, 3), idx[..., [0, 3, 6, 9]])
    x = (pts * enc.input_scale).transpose(1, 2).unsqueeze(1)
    f1 = enc.stages[0](x, idx[..., :4], nrm.transpose(1, 2).unsqueeze(1))
    f2 = enc.stages[1](f1, idx[..., [0, 3, 6, 9]])
    local = torch.cat([f1, f2], dim=1)
    torch.testing.assert_close(enc(pts, nrm, knn_idx=idx)[:, :12], local)
    # the default graph is built with graph_k neighbours, so both calls agree
    torch.testing.assert_close(enc(pts, nrm), enc(pts, nrm, knn_idx=idx))
    with pytest.raises(So3poseError, match="dilations"):
        VNPointEncoder(channels=(6, 6), dilations=(1,))


def test_region_pool_is_the_neighbourhood_mean():
    torch.manual_seed(0)
    enc = VNPointEncoder(k=4, channels=(6, 6), dilations=(1, 4), global_pool="region").double()
    enc.eval()
    pts, nrm = _cloud()
    idx = knn_indices(pts, 16)
    out = enc(pts, nrm, knn_idx=idx)
    local = out[:, :12]
    glob = enc.global_block(local)
    per_point = glob.permute(0, 3, 1, 2)  # (B, N, Cg, 3)
    rows = torch.arange(2)[:, None, None]
    expected = per_point[rows, idx[:, :, ::2]].mean(2).permute(0, 2, 3, 1)  # (B, Cg, 3, N)
    torch.testing.assert_close(out[:, 12:], expected)
    with pytest.raises(So3poseError, match="global_pool"):
        VNPointEncoder(global_pool="object")


@pytest.mark.parametrize("cls", [VNPointEncoder, PointEncoderBaseline])
@pytest.mark.parametrize("case", ["zeros", "duplicates", "few_points"])
def test_degenerate_clouds_are_finite(cls, case):
    torch.manual_seed(0)
    enc = cls(k=16).train()
    pts, nrm = _cloud(dtype=torch.float32, n=50)
    if case == "zeros":
        pts, nrm = torch.zeros_like(pts), torch.zeros_like(nrm)
    elif case == "duplicates":
        pts = pts[:, :1].expand(-1, 50, -1).clone()  # all points equal, and centred
        pts = pts - pts.mean(1, keepdim=True)
    else:
        pts, nrm = pts[:, :5], nrm[:, :5]  # fewer points than k
    pts.requires_grad_(True)
    for mode in (True, False):
        enc.train(mode)
        enc.zero_grad()
        out = enc(pts, nrm)
        out.square().mean().backward()
        assert torch.isfinite(out).all()
        assert pts.grad is not None and torch.isfinite(pts.grad).all()
        assert all(torch.isfinite(p.grad).all() for p in enc.parameters() if p.grad is not None)


@pytest.mark.parametrize("cls", [VNPointEncoder, PointEncoderBaseline])
def test_bad_inputs_raise(cls):
    enc = cls()
    pts, nrm = _cloud(dtype=torch.float32)
    with pytest.raises(So3poseError, match="points must have shape"):
        enc(pts[0], nrm)
    with pytest.raises(So3poseError, match="normals are required"):
        enc(pts, None)
    with pytest.raises(So3poseError, match="normals must have shape"):
        enc(pts, nrm[:, :10])
    with pytest.raises(So3poseError, match="knn_idx"):
        enc(pts, nrm, knn_idx=torch.zeros(2, 10, 4, dtype=torch.int64))


def test_encoder_equivariant_in_train_mode_with_per_sample_rotations():
    """Batch statistics are taken on rotation-invariant norms: train mode is equivariant too."""
    from so3pose.testing import random_rotations

    torch.manual_seed(0)
    enc = VNPointEncoder(channels=(8, 8), k=8).double().train()
    pts, nrm = _cloud()
    R = random_rotations(2, torch.Generator().manual_seed(3))
    with torch.no_grad():
        out = enc(pts, nrm)
        out_r = enc(pts @ R.transpose(1, 2), nrm @ R.transpose(1, 2))
    torch.testing.assert_close(out_r, torch.einsum("bij,bcjn->bcin", R, out))


def test_eval_chunking_gives_the_same_features():
    torch.manual_seed(0)
    pts, nrm = _cloud(n=150)
    enc = VNPointEncoder(channels=(8, 8), point_chunk=64).double()
    _warm(enc.float(), pts, nrm)
    enc.double().eval()
    whole = VNPointEncoder(channels=(8, 8), point_chunk=10**6).double().eval()
    whole.load_state_dict(enc.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(enc(pts, nrm), whole(pts, nrm), rtol=1e-12, atol=1e-12)
    # with gradients too (eval-mode BN is elementwise)
    p1, p2 = pts.clone().requires_grad_(True), pts.clone().requires_grad_(True)
    enc(p1, nrm).square().sum().backward()
    whole(p2, nrm).square().sum().backward()
    torch.testing.assert_close(p1.grad, p2.grad, rtol=1e-10, atol=1e-10)
