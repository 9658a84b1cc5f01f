"""The crop networks of issue 17 are exactly SO(3)-equivariant (float64), and the check can fail."""

import pytest
import torch

from so3pose.errors import So3poseError
from so3pose.models.crop_nets import CANDIDATES, CropCanonNet, make_crop_net
from so3pose.nn import vn_layers
from so3pose.testing import assert_equivariant

SPEC = {"points": "vector", "normals": "vector"}


def _inputs(b: int = 2, n: int = 40, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    p = 0.05 * torch.randn(b, n, 3, generator=g)
    return {
        "points": p - p.mean(1, keepdim=True),
        "normals": torch.nn.functional.normalize(torch.randn(b, n, 3, generator=g), dim=-1),
        "rgb": torch.rand(b, n, 3, generator=g),
        "cls": torch.tensor([0, 2][:b]),
    }


def _net(candidate: str) -> torch.nn.Module:
    torch.manual_seed(0)
    net = make_crop_net(candidate, 3, 5)
    net.train()  # a few steps of batch statistics, so that BN is not the identity
    with torch.no_grad():
        for s in range(3):
            net(**_inputs(4, 40, s) | {"cls": torch.tensor([0, 1, 2, 1])})
    return net


EQUIVARIANT = ("canon", "vn")  # "plain" is the non-equivariant baseline


@pytest.mark.parametrize("candidate", EQUIVARIANT)
def test_equivariant_float64(candidate: str) -> None:
    err = assert_equivariant(_net(candidate), _inputs(), SPEC, "vector", rtol=1e-5, n_trials=3)
    assert err < 1e-5


def test_plain_baseline_is_not_equivariant() -> None:
    assert set(CANDIDATES) == {*EQUIVARIANT, "plain"}
    with pytest.raises(AssertionError, match="not equivariant"):
        assert_equivariant(_net("plain"), _inputs(), SPEC, "vector", rtol=1e-5)


@pytest.mark.parametrize("candidate", EQUIVARIANT)
def test_check_fails_on_a_vn_linear_with_a_bias(candidate: str, monkeypatch) -> None:
    net = _net(candidate)
    mix = vn_layers._mix
    monkeypatch.setattr(vn_layers, "_mix", lambda w, x: mix(w, x) + 0.05)  # a bias: not equivariant
    with pytest.raises(AssertionError, match="not equivariant"):
        assert_equivariant(net, _inputs(), SPEC, "vector", rtol=1e-5)


def test_canon_check_fails_with_a_fixed_frame(monkeypatch) -> None:
    net = _net("canon")
    eye = lambda self, p, n, k: torch.eye(3, dtype=p.dtype).expand(len(p), 3, 3)  # noqa: E731
    monkeypatch.setattr(CropCanonNet, "frame", eye)
    with pytest.raises(AssertionError, match="not equivariant"):
        assert_equivariant(net, _inputs(), SPEC, "vector", rtol=1e-5)


def test_canonical_frame_is_a_rotation() -> None:
    net = _net("canon").double().eval()
    x = {k: (v.double() if v.is_floating_point() else v) for k, v in _inputs().items()}
    from so3pose.nn.knn import knn_indices

    u = net.frame(x["points"], x["normals"], knn_indices(x["points"], 16))
    eye = torch.eye(3, dtype=torch.float64).expand_as(u)
    assert torch.allclose(u @ u.transpose(1, 2), eye, atol=1e-6)  # EPS guard: ~1e-8
    assert torch.allclose(torch.linalg.det(u), torch.ones(len(u), dtype=torch.float64))


@pytest.mark.parametrize("candidate", sorted(CANDIDATES))
def test_output_shape_and_bad_input(candidate: str) -> None:
    net = _net(candidate).eval()
    with torch.no_grad():
        assert net(**_inputs()).shape == (2, 5, 40, 3)
    with pytest.raises(So3poseError, match="class indices"):
        net(**_inputs() | {"cls": torch.tensor([0, 3])})
    with pytest.raises(So3poseError, match="must match points"):
        net(**_inputs() | {"rgb": torch.rand(2, 39, 3)})


def test_unknown_candidate() -> None:
    with pytest.raises(So3poseError, match="unknown candidate"):
        make_crop_net("nope", 3, 5)
