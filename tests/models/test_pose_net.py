"""Tests of the assembled SO(3)-Pose network, its variants, config and losses."""

import dataclasses
import json

import pytest
import torch
import torch.nn.functional as F

from so3pose.errors import So3poseError
from so3pose.models import MODEL_NAMES, build_model, build_model_from_config, model_config
from so3pose.testing import assert_equivariant, assert_invariant, random_rotations

H, W, N, B = 64, 80, 256, 2


def _batch(n_objects=5, n_kp=8, seed=0, dtype=torch.float32):
    """A random batch following the model contract (camera-frame points, not centred)."""
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(B, N, 3, generator=g) * 0.05 + torch.tensor([0.02, -0.01, 0.6])
    labels = torch.randint(0, n_objects + 1, (B, N), generator=g)
    fg = (labels > 0).float()[:, None, :, None]
    batch = {
        "rgb": torch.rand(B, 3, H, W, generator=g),
        "points": points,
        "normals": F.normalize(torch.randn(B, N, 3, generator=g), dim=-1),
        "pix_idx": torch.randint(0, H * W, (B, N), generator=g),
        "labels": labels,
        "kp_ofst": torch.randn(B, n_kp, N, 3, generator=g) * 0.05 * fg,
        "ctr_ofst": torch.randn(B, 1, N, 3, generator=g) * 0.05 * fg,
    }
    return {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in batch.items()}


def _model(name, **kw):
    torch.manual_seed(0)
    return build_model(name, **kw)


def _point_fn(model, batch, keys):
    """Model outputs as a function of (points, normals) with the image and pixels fixed."""

    def fn(points, normals):
        out = model({**batch, "points": points, "normals": normals})
        return tuple(out[k] for k in keys)

    return fn


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_output_shapes_every_variant(name):
    model = _model(name, n_objects=3, n_keypoints=4).eval()
    with torch.no_grad():
        out = model(_batch(n_objects=3, n_kp=4))
    assert out["seg_logits"].shape == (B, 4, N)
    assert out["kp_ofst"].shape == (B, 4, N, 3)
    assert out["ctr_ofst"].shape == (B, 1, N, 3)
    for key in ("seg_logits", "kp_ofst", "ctr_ofst"):
        assert torch.isfinite(out[key]).all()


@pytest.mark.parametrize("name", ["E+F", "E+F+S"])
def test_seg_logits_invariant(name):
    model = _model(name).double().eval()
    batch = _batch(dtype=torch.float64)
    fn = _point_fn(model, batch, ["seg_logits"])
    err = assert_invariant(fn, (batch["points"], batch["normals"]), ("vector", "vector"))
    assert err <= 1e-6


@pytest.mark.parametrize("name", ["E", "baseline"])
def test_seg_logits_not_invariant_without_e2i_or_vn(name):
    """The same check fails for E (flattened vectors) and for the baseline encoder."""
    model = _model(name).double().eval()
    batch = _batch(dtype=torch.float64)
    fn = _point_fn(model, batch, ["seg_logits"])
    with pytest.raises(AssertionError, match="not invariant"):
        assert_invariant(fn, (batch["points"], batch["normals"]), ("vector", "vector"))


@pytest.mark.parametrize(
    "options",
    [{}, {"vn_dilations": (1, 2, 4)}, {"vn_dilations": (1, 2, 4), "instance_context": True}],
)
def test_strict_head_equivariant(options):
    model = _model("E+F+S", strict_kp_head=True, **options).double().eval()
    batch = _batch(dtype=torch.float64)
    fn = _point_fn(model, batch, ["kp_ofst", "ctr_ofst", "seg_logits"])
    err = assert_equivariant(
        fn,
        (batch["points"], batch["normals"]),
        ("vector", "vector"),
        out_spec=("vector", "vector", None),
    )
    assert err <= 1e-6


def test_dilations_config():
    assert model_config("small", vn_dilations=(1, 2, 4)).graph_k == 64
    assert model_config("small").graph_k == 16
    with pytest.raises(So3poseError, match="vn_dilations"):
        build_model("small", vn_dilations=(1, 2))


def test_concat_head_not_equivariant():
    model = _model("E+F+S").double().eval()
    batch = _batch(dtype=torch.float64)
    fn = _point_fn(model, batch, ["kp_ofst"])
    with pytest.raises(AssertionError, match="not equivariant"):
        assert_equivariant(fn, (batch["points"], batch["normals"]), ("vector", "vector"), "vector")


def test_so3_loss_zero_for_strict_head_positive_for_concat():
    batch = _batch(dtype=torch.float64)
    strict = _model("E+F+S", strict_kp_head=True).double().eval()
    concat = _model("E+F+S").double().eval()
    with torch.no_grad():
        out_s, out_c = strict(batch), concat(batch)
        loss_s = strict.compute_losses(batch, out_s)["so3"].item()
        loss_c = concat.compute_losses(batch, out_c)["so3"].item()
    scale = out_c["kp_ofst"].abs().mean().item()  # typical offset magnitude at init
    assert loss_s <= 1e-6
    assert loss_c > 0.1 * scale


def test_translation_invariance_by_centring():
    model = _model("E+F+S").double().eval()
    batch = _batch(dtype=torch.float64)
    with torch.no_grad():
        out = model(batch)
        moved = model({**batch, "points": batch["points"] + torch.tensor([0.3, -0.2, 0.5])})
    for key in ("seg_logits", "kp_ofst", "ctr_ofst"):
        torch.testing.assert_close(moved[key], out[key], rtol=1e-9, atol=1e-9)


def test_compute_losses_keys_and_weights():
    model = _model("E+F+S")
    batch = _batch()
    losses = model.compute_losses(batch, model(batch))
    assert set(losses) == {"seg", "kp", "ctr", "so3", "total"}
    expected = losses["seg"] + losses["kp"] + losses["ctr"] + 0.5 * losses["so3"]
    torch.testing.assert_close(losses["total"], expected)
    assert losses["so3"] > 0
    no_so3 = _model("E+F")
    assert no_so3.compute_losses(batch, no_so3(batch))["so3"].item() == 0.0


def test_so3_rotation_fresh_each_call():
    model = _model("E+F+S").eval()
    batch = _batch()
    with torch.no_grad():
        out = model(batch)
        a = model.compute_losses(batch, out)["so3"].item()
        b = model.compute_losses(batch, out)["so3"].item()
    assert a != b


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_two_adam_steps_reduce_loss(name):
    model = _model(name).train()
    batch = _batch()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    totals = []
    for _ in range(3):
        torch.manual_seed(1)  # same SO3 rotation at every step: compare like with like
        losses = model.compute_losses(batch, model(batch))
        assert all(torch.isfinite(v) for v in losses.values())
        totals.append(losses["total"].item())
        opt.zero_grad()
        losses["total"].backward()
        opt.step()
    assert totals[2] < totals[0], totals


def test_degenerate_points_no_nan():
    """All points identical (zero vectors after centring): finite outputs and gradients."""
    model = _model("E+F+S", strict_kp_head=True).train()
    batch = _batch()
    batch["points"] = torch.full((B, N, 3), 0.5)
    losses = model.compute_losses(batch, model(batch))
    losses["total"].backward()
    assert torch.isfinite(losses["total"])
    for p in model.parameters():
        assert p.grad is None or torch.isfinite(p.grad).all()


def test_config_roundtrip_json():
    model = _model("E+F+S", n_objects=3)
    cfg = json.loads(json.dumps(dataclasses.asdict(model.cfg)))
    torch.manual_seed(0)
    rebuilt = build_model_from_config(cfg)
    assert rebuilt.cfg == model.cfg
    sd_a, sd_b = model.state_dict(), rebuilt.state_dict()
    assert sd_a.keys() == sd_b.keys()
    assert all(sd_a[k].shape == sd_b[k].shape for k in sd_a)


def test_variant_configs():
    assert model_config("small").so3_weight == 0.5
    assert model_config("E").fusion is False and model_config("E").so3_weight == 0.0
    assert model_config("E+F").so3_weight == 0.0
    assert model_config("baseline").point_encoder == "baseline"
    paper = model_config("paper")
    assert (paper.rgb_arch, paper.n_points, paper.image_size) == ("resnet34", 12800, (480, 640))
    assert model_config("E+F+S").rgb_pretrained is False


def test_bad_configs_and_batches():
    with pytest.raises(So3poseError, match="unknown model"):
        build_model("huge")
    with pytest.raises(So3poseError, match="unknown model option"):
        build_model("small", n_object=3)
    with pytest.raises(So3poseError, match="strict_kp_head"):
        build_model("E", strict_kp_head=True)
    with pytest.raises(So3poseError, match="unknown model config keys"):
        build_model_from_config({"bogus": 1})
    model = _model("small")
    batch = _batch()
    del batch["normals"]
    with pytest.raises(So3poseError, match="normals"):
        model(batch)
    with pytest.raises(So3poseError, match="pix_idx"):
        model({**_batch(), "pix_idx": torch.zeros(B, N + 1, dtype=torch.long)})
    wrong_k = _batch(n_kp=3)
    with pytest.raises(So3poseError, match="n_keypoints"):
        model.compute_losses(wrong_k, model(_batch()))


def test_rotation_helper_is_proper():
    R = random_rotations(4, torch.Generator().manual_seed(0))
    torch.testing.assert_close(torch.det(R), torch.ones(4, dtype=torch.float64))
