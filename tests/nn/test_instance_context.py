"""Tests of the object-level context of the offset heads."""

import torch

from so3pose.nn.instance_context import InstanceContext
from so3pose.testing import assert_equivariant


def _inputs(b=2, c=5, n=60, groups=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    f = torch.randn(b, c, 3, n, generator=g, dtype=torch.float64)
    pts = torch.randn(b, n, 3, generator=g, dtype=torch.float64) * 0.1
    logits = torch.randn(b, groups, n, generator=g, dtype=torch.float64)
    return f, pts - pts.mean(1, keepdim=True), logits


def test_context_is_the_mean_over_the_predicted_object():
    torch.manual_seed(0)
    ctx = InstanceContext(5, 3).double()
    f, pts, logits = _inputs()
    out = ctx(f, pts, logits)
    assert out.shape == (2, 4, 3, 60)
    labels = logits.argmax(1)
    proj = ctx.project(f)
    for b in range(2):
        for i in range(60):
            same = labels[b] == labels[b, i]
            torch.testing.assert_close(out[b, :3, :, i], proj[b][..., same].mean(-1))
            centroid = pts[b][same].mean(0) * ctx.input_scale
            torch.testing.assert_close(out[b, 3, :, i], pts[b, i] * ctx.input_scale - centroid)


def test_context_equivariant_with_fixed_labels():
    torch.manual_seed(0)
    ctx = InstanceContext(5, 3).double()
    f, pts, logits = _inputs()

    def fn(f_vec, p):
        return ctx(f_vec.permute(0, 2, 3, 1), p, logits)  # vectors last for the helper

    err = assert_equivariant(
        fn, (f.permute(0, 3, 1, 2), pts), ("vector", "vector"), out_spec="vn", rtol=1e-9
    )
    assert err < 1e-12
