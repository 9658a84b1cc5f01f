"""ONNX export and the ONNX Runtime backend: same outputs as PyTorch (to 1e-4), CLI, errors."""

import numpy as np
import pytest
import torch

from so3pose.errors import So3poseError

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from so3pose.export import (  # noqa: E402
    MatrixAdaptiveAvgPool2d,
    example_inputs,
    export_onnx,
    gather_neighbors_rows,
    read_metadata,
)
from so3pose.models import build_model  # noqa: E402
from so3pose.runtime_onnx import OnnxNetwork, onnx_estimator  # noqa: E402

TINY = dict(
    n_objects=3,
    vn_channels=(4, 8, 8),
    k=8,
    rgb_channels=8,
    rgb_psp_channels=16,
    rgb_up_channels=(8, 8, 8),
    inv_channels=8,
    head_hidden=16,
)
SIZE = (40, 56)  # 5x7 at stride 8: the pyramid bins 2, 3, 6 do not divide it


def _tiny_model(seed: int = 0, **overrides) -> torch.nn.Module:
    """A tiny model with random BN statistics and larger output weights (non-trivial outputs)."""
    torch.manual_seed(seed)
    model = build_model("small", **{**TINY, **overrides})
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
                mod.running_mean.uniform_(-0.2, 0.2, generator=g)
                mod.running_var.uniform_(0.5, 2.0, generator=g)
        for name, p in model.named_parameters():
            if "head" in name and p.dim() > 1:
                p.mul_(10.0)
    return model.eval()


def _batch(model, n, batch_size=2, seed=1):
    x = example_inputs(model, n, SIZE, batch_size=batch_size, seed=seed)
    return dict(zip(("rgb", "points", "normals", "pix_idx"), x[:4], strict=False))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    model = _tiny_model()
    path = tmp_path_factory.mktemp("onnx") / "tiny.onnx"
    export_onnx(model, path, n_points=300, image_size=SIZE)
    return model, path


def test_matrix_adaptive_pool_equals_torch():
    x = torch.randn(2, 3, 7, 10, dtype=torch.float64)
    for bins in (1, 2, 3, 6, (4, 9)):
        ref = torch.nn.AdaptiveAvgPool2d(bins)(x)
        out = MatrixAdaptiveAvgPool2d(bins)(x)
        assert out.shape == ref.shape
        assert torch.allclose(out, ref, atol=1e-12)


def test_row_gather_equals_gather_neighbors():
    from so3pose.nn.knn import gather_neighbors

    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 5, 3, 40, generator=g)
    idx = torch.randint(0, 40, (2, 17, 6), generator=g)
    assert torch.equal(gather_neighbors_rows(x, idx), gather_neighbors(x, idx))


@pytest.mark.parametrize("n_points,batch_size", [(300, 2), (257, 1), (1100, 1)])
def test_onnx_outputs_match_pytorch(exported, n_points, batch_size):
    model, path = exported
    net = OnnxNetwork(path, threads=1)
    batch = _batch(model, n_points, batch_size)
    with torch.no_grad():
        ref = model(batch)
    out = net(batch)
    for key in ("seg_logits", "kp_ofst", "ctr_ofst"):
        assert out[key].shape == ref[key].shape
        scale = float(ref[key].abs().max())
        assert scale > 1e-2, "outputs too small for a meaningful comparison"
        assert float((out[key] - ref[key]).abs().max()) <= 1e-4, key


@pytest.mark.parametrize(
    "overrides",
    [
        {"point_encoder": "baseline", "strict_kp_head": True},
        {"strict_kp_head": True, "vn_dilations": (1, 2, 2), "instance_context": True},
    ],
)
def test_variant_export_matches(tmp_path, overrides):
    model = _tiny_model(**overrides)
    path = export_onnx(model, tmp_path / "v.onnx", n_points=200, image_size=SIZE)
    batch = _batch(model, 333, batch_size=1)
    with torch.no_grad():
        ref = model(batch)
    out = OnnxNetwork(path, threads=1)(batch)
    for key in ("seg_logits", "kp_ofst", "ctr_ofst"):
        assert float((out[key] - ref[key]).abs().max()) <= 1e-4, key


def test_comparison_can_fail(exported):
    """Another model's outputs differ far beyond the tolerance (the check is sensitive)."""
    _, path = exported
    other = _tiny_model(seed=5)
    batch = _batch(other, 300)
    with torch.no_grad():
        ref = other(batch)
    out = OnnxNetwork(path, threads=1)(batch)
    assert float((out["seg_logits"] - ref["seg_logits"]).abs().max()) > 1e-3


def test_wrong_image_size_and_bad_files(exported, tmp_path):
    model, path = exported
    net = OnnxNetwork(path, threads=1)
    batch = _batch(model, 64)
    batch["rgb"] = torch.rand(2, 3, 48, 64)
    with pytest.raises(So3poseError, match="re-export"):
        net(batch)
    with pytest.raises(So3poseError, match="not found"):
        OnnxNetwork(tmp_path / "missing.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file")
    with pytest.raises(So3poseError, match="ONNX"):
        OnnxNetwork(bad)
    meta = read_metadata(path)
    assert meta["image_size"] == list(SIZE) and meta["k"] == TINY["k"]


def test_lazy_export_any_size():
    model = _tiny_model()
    net = OnnxNetwork(model=model, threads=1)
    batch = _batch(model, 200, batch_size=1)
    batch["rgb"] = torch.rand(1, 3, 32, 48)
    batch["pix_idx"] = batch["pix_idx"] % (32 * 48)
    with torch.no_grad():
        ref = model(batch)
    out = net(batch)
    assert float((out["kp_ofst"] - ref["kp_ofst"]).abs().max()) <= 1e-4


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A run folder with a checkpoint of the tiny model (no training: weights as built)."""
    import dataclasses

    from so3pose.engine.checkpoint import save_checkpoint

    model = _tiny_model()
    rng = np.random.default_rng(0)
    run = tmp_path_factory.mktemp("run")
    (run / "checkpoints").mkdir()
    ids = [1, 2, 3]
    save_checkpoint(
        run / "checkpoints" / "last.pt",
        model_name="small",
        model_config=dataclasses.asdict(model.cfg),
        obj_ids=ids,
        keypoints={str(i): torch.tensor(rng.uniform(-0.05, 0.05, (9, 3))) for i in ids},
        model_points={str(i): torch.tensor(rng.uniform(-0.05, 0.05, (200, 3))) for i in ids},
        diameters={str(i): 0.1 for i in ids},
        model=model.state_dict(),
        train_config={"n_points": 256, "image_scale": 1.0},
    )
    return run


def _frame():
    """A 40x56 RGB-D frame: a tilted plane 0.5-0.6 m away, random colours."""
    rng = np.random.default_rng(3)
    H, W = SIZE
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = (0.5 + 0.1 * np.linspace(0, 1, W)[None, :] * np.ones((H, 1))).astype(np.float32)
    K = np.array([[60.0, 0, W / 2], [0, 60.0, H / 2], [0, 0, 1]])
    return rgb, depth, K


def test_cli_export_and_onnx_estimator(checkpoint, tmp_path):
    from so3pose.cli import main
    from so3pose.estimator import Estimator

    out = tmp_path / "model.onnx"
    argv = ["export", "--run", str(checkpoint), "--format", "onnx", "--out", str(out),
            "--image-size", f"{SIZE[0]}x{SIZE[1]}"]  # fmt: skip
    assert main(argv) == 0
    meta = read_metadata(out)
    assert meta["obj_ids"] == [1, 2, 3] and meta["image_size"] == list(SIZE)

    rgb, depth, K = _frame()
    est_t = Estimator.from_checkpoint(checkpoint, device="cpu")
    est_o = onnx_estimator(checkpoint, out, threads=1)
    batch = est_t.frame_batch(rgb, depth, K)
    with torch.no_grad():
        ref = est_t.model(batch)
    got = est_o.model(batch)
    for key in ("seg_logits", "kp_ofst", "ctr_ofst"):
        assert float((got[key] - ref[key]).abs().max()) <= 1e-4
    poses_t, poses_o = est_t.predict(rgb, depth, K), est_o.predict(rgb, depth, K)
    assert [p[0] for p in poses_t] == [p[0] for p in poses_o]
    for (_, R1, t1, s1), (_, R2, t2, s2) in zip(poses_t, poses_o, strict=True):
        assert np.allclose(R1, R2, atol=1e-3) and np.allclose(t1, t2, atol=1e-4)
        assert abs(s1 - s2) < 1e-3


def test_cli_export_errors(checkpoint, tmp_path, capsys):
    from so3pose.cli import main

    assert main(["export", "--run", str(checkpoint), "--out", str(tmp_path / "m.txt")]) != 0
    assert main(["export", "--run", str(tmp_path / "nope"), "--out", str(tmp_path / "m.onnx")]) != 0
    bad_size = ["export", "--run", str(checkpoint), "--out", str(tmp_path / "m.onnx"),
                "--image-size", "big"]  # fmt: skip
    assert main(bad_size) != 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and "--image-size" in err


def test_load_estimator_backends(checkpoint, tmp_path):
    from so3pose.runtime_onnx import load_estimator

    assert not isinstance(load_estimator(checkpoint, "cpu").model, OnnxNetwork)
    assert isinstance(load_estimator(checkpoint, "cpu", "onnx").model, OnnxNetwork)
    with pytest.raises(So3poseError, match="backend"):
        load_estimator(checkpoint, "cpu", "tensorrt")
    with pytest.raises(So3poseError, match="CPU"):
        load_estimator(checkpoint, "cuda", "onnx")
    other = export_onnx(_tiny_model(), tmp_path / "o.onnx", 64, SIZE, metadata={"obj_ids": [7]})
    with pytest.raises(So3poseError, match="exported for objects"):
        load_estimator(checkpoint, "cpu", "onnx", onnx_path=other)


def test_load_estimator_points_override(checkpoint):
    from so3pose.runtime_onnx import load_estimator

    trained = load_estimator(checkpoint, "cpu").n_points
    for backend in ("torch", "onnx"):
        est = load_estimator(checkpoint, "cpu", backend, n_points=3 * trained)
        assert est.n_points == 3 * trained and est.points_per_pass == trained
        batch = est.frame_batch(*_frame())
        assert batch["points"].shape[1] == 3 * trained
        out = est.network_outputs(batch)  # three passes of the training count, joined
        assert out["seg_logits"].shape[2] == out["kp_ofst"].shape[2] == 3 * trained
        for i in range(3):  # each slice is what the network gives on those points alone
            part = {k: batch[k][:, i * trained : (i + 1) * trained]
                    for k in ("points", "normals", "pix_idx")}  # fmt: skip
            alone = est.model({**batch, **part})
            for k in ("seg_logits", "kp_ofst", "ctr_ofst"):
                got = out[k][:, :, i * trained : (i + 1) * trained]
                torch.testing.assert_close(got, alone[k].float(), rtol=1e-5, atol=1e-5)
    with pytest.raises(So3poseError, match="--points"):
        load_estimator(checkpoint, "cpu", n_points=0)


def test_predict_cli_onnx_backend(checkpoint, tmp_path):
    import json

    import cv2

    from so3pose.cli import main

    rgb, depth, K = _frame()
    cv2.imwrite(str(tmp_path / "rgb.png"), np.ascontiguousarray(rgb[:, :, ::-1]))
    np.save(tmp_path / "depth.npy", depth)
    base = ["predict", "--run", str(checkpoint), "--rgb", str(tmp_path / "rgb.png"),
            "--depth", str(tmp_path / "depth.npy"), "--depth-scale", "1000",
            "--K", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "--device", "cpu"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "t.json")]) == 0
    assert main([*base, "--out", str(tmp_path / "o.json"), "--backend", "onnx"]) == 0
    pt = json.loads((tmp_path / "t.json").read_text())["poses"]
    po = json.loads((tmp_path / "o.json").read_text())["poses"]
    assert [p["obj_id"] for p in pt] == [p["obj_id"] for p in po]
    for a, b in zip(pt, po, strict=True):
        assert np.allclose(a["R"], b["R"], atol=1e-3) and np.allclose(a["t"], b["t"], atol=1e-4)
    assert main([*base, "--out", str(tmp_path / "x.json"), "--backend", "onnx",
                 "--onnx", str(tmp_path / "missing.onnx")]) != 0  # fmt: skip


# ---- stage 2: the crop network ----------------------------------------------------------------


def _crop_net(candidate: str, seed: int = 0, n_classes: int = 3) -> torch.nn.Module:
    """A crop network with batch-norm statistics of a few batches (BN is not the identity)."""
    from so3pose.models.crop_nets import make_crop_net

    torch.manual_seed(seed)
    net = make_crop_net(candidate, n_classes, 9).train()
    with torch.no_grad():
        for s in range(3):
            net(*_crops(4, 64, seed=10 + s, n_classes=n_classes))
    return net.eval()


def _crops(b: int, n: int, seed: int = 1, n_classes: int = 3) -> tuple[torch.Tensor, ...]:
    from so3pose.export import crop_example_inputs

    net = type("Classes", (), {"n_classes": n_classes, "knn_k": lambda self, p: 2})()
    return crop_example_inputs(net, n, batch_size=b, seed=seed)[:4]  # type: ignore[arg-type]


@pytest.mark.parametrize("candidate", ["canon", "vn", "plain"])
def test_crop_onnx_matches_pytorch(tmp_path, candidate):
    from so3pose.export import export_crop_onnx
    from so3pose.runtime_onnx import OnnxCropNetwork

    net = _crop_net(candidate)
    path = export_crop_onnx(net, tmp_path / "crop.onnx", n_points=100, metadata={"x": 1})
    meta = read_metadata(path)
    assert meta["kind"] == "crop-network" and meta["n_out"] == 9 and meta["x"] == 1
    onnx_net = OnnxCropNetwork(path, threads=1)
    for b, n in ((5, 128), (1, 40), (2, 300)):  # other crop counts and sizes than exported
        crops = _crops(b, n)
        with torch.no_grad():
            ref = net(*crops)
        out = onnx_net(*crops)
        assert out.shape == ref.shape == (b, 9, n, 3) and float(ref.abs().max()) > 1e-2
        assert float((out - ref).abs().max()) <= 1e-5, (b, n)
    lazy = OnnxCropNetwork(net=net, threads=1)(*_crops(3, 64))  # exported on first use
    with torch.no_grad():
        assert float((lazy - net(*_crops(3, 64))).abs().max()) <= 1e-5
    other = _crop_net(candidate, seed=5)  # the comparison can fail
    with torch.no_grad():
        assert float((onnx_net(*_crops(2, 64)) - other(*_crops(2, 64))).abs().max()) > 1e-3


def test_crop_onnx_bad_files(exported, tmp_path):
    from so3pose.runtime_onnx import OnnxCropNetwork

    _, stage1_file = exported
    with pytest.raises(So3poseError, match="not an so3pose crop-network export"):
        OnnxCropNetwork(stage1_file)
    with pytest.raises(So3poseError, match="not found"):
        OnnxCropNetwork(tmp_path / "missing.onnx")


@pytest.fixture()
def stage2_checkpoint(checkpoint, tmp_path):
    """A copy of ``checkpoint`` with a (random) canon crop stage for its objects beside it.

    Stage 1's centre offsets are zeroed: its centre votes then lie on the frame's surface, so
    that the balls of stage 2 hold pixels and crops are cut."""
    import shutil

    from so3pose.stage2 import CropStage, save_crop_stage

    run = tmp_path / "run"
    shutil.copytree(checkpoint, run)
    doc = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    for name in ("ctr_head.mlp.3.weight", "ctr_head.mlp.3.bias"):
        doc["model"][name].zero_()
    torch.save(doc, run / "checkpoints" / "last.pt")
    kp = {o: np.random.default_rng(o).uniform(-0.05, 0.05, (9, 3)) for o in (1, 2, 3)}
    save_crop_stage(run / "stage2.pt", CropStage(_crop_net("canon"), [1, 2, 3], kp, 128, "canon"))
    return run


def _same_poses(est_t, est_o) -> None:
    """Torch and ONNX estimators give the same poses of ``_frame()``, stage 2 cutting crops."""
    rgb, depth, K = _frame()
    n_before = est_o.stage2.n_crops
    poses_t, poses_o = est_t.predict(rgb, depth, K), est_o.predict(rgb, depth, K)
    assert est_o.stage2.n_crops > n_before and poses_t
    assert [p[0] for p in poses_t] == [p[0] for p in poses_o]
    for (_, R1, t1, s1), (_, R2, t2, s2) in zip(poses_t, poses_o, strict=True):
        assert np.allclose(R1, R2, atol=1e-4) and np.allclose(t1, t2, atol=1e-5)
        assert abs(s1 - s2) < 1e-4


def test_export_writes_the_crop_network_and_onnx_runs_it(stage2_checkpoint, tmp_path, capsys):
    from so3pose.cli import main
    from so3pose.runtime_onnx import OnnxCropNetwork, load_estimator
    from so3pose.stage2 import save_crop_stage

    out = tmp_path / "model.onnx"
    argv = ["export", "--run", str(stage2_checkpoint), "--out", str(out),
            "--image-size", f"{SIZE[0]}x{SIZE[1]}"]  # fmt: skip
    assert main(argv) == 0
    crop = tmp_path / "model.stage2.onnx"
    assert "stage-2 canon crop network" in capsys.readouterr().out and crop.is_file()
    meta = read_metadata(crop)
    assert meta["obj_ids"] == [1, 2, 3] and meta["n_points"] == 128
    est_o = load_estimator(stage2_checkpoint, "cpu", "onnx", onnx_path=out, threads=1)
    assert isinstance(est_o.stage2.net, OnnxCropNetwork) and est_o.stage2.net.net is None
    _same_poses(load_estimator(stage2_checkpoint, "cpu"), est_o)
    stage = load_estimator(stage2_checkpoint, "cpu").stage2  # a re-trained stage 2 ...
    stage.net = _crop_net("canon", seed=3)
    save_crop_stage(stage2_checkpoint / "stage2.pt", stage)
    with pytest.raises(So3poseError, match="was not exported from"):  # ... not with a stale graph
        load_estimator(stage2_checkpoint, "cpu", "onnx", onnx_path=out)


def test_a_stage_2_of_two_networks_exports_one_graph_each(stage2_checkpoint, tmp_path):
    """A second crop network for object 3 (``--part three``): its own graph beside the main one,
    and ONNX Runtime gives the poses torch gives."""
    from so3pose.export import export_run
    from so3pose.runtime_onnx import OnnxCropNetwork, load_estimator
    from so3pose.stage2 import CropStage, CropStages, save_stage_part

    kp = {3: np.random.default_rng(7).uniform(-0.05, 0.05, (9, 3))}
    part = CropStage(_crop_net("canon", seed=5, n_classes=1), [3], kp, 128, "canon", name="three")
    save_stage_part(stage2_checkpoint / "stage2.pt", part)
    out = tmp_path / "model.onnx"
    written = export_run(stage2_checkpoint, out, SIZE)
    assert [p.name for p in written] == [
        "model.onnx",
        "model.stage2.onnx",
        "model.stage2.three.onnx",
    ]
    meta = read_metadata(written[2])
    assert meta["part"] == "three" and meta["obj_ids"] == [3]
    est_t = load_estimator(stage2_checkpoint, "cpu")
    est_o = load_estimator(stage2_checkpoint, "cpu", "onnx", onnx_path=out, threads=1)
    assert isinstance(est_o.stage2, CropStages)
    assert all(isinstance(p.net, OnnxCropNetwork) and p.net.net is None for p in est_o.stage2.parts)
    _same_poses(est_t, est_o)
    assert est_o.stage2.parts[1].n_crops > 0  # object 3 went to its own network


def test_onnx_backend_exports_the_crop_network_on_first_use(stage2_checkpoint):
    from so3pose.runtime_onnx import OnnxCropNetwork, load_estimator

    est_o = load_estimator(stage2_checkpoint, "cpu", "onnx", threads=1)
    assert isinstance(est_o.stage2.net, OnnxCropNetwork) and est_o.stage2.net.net is not None
    _same_poses(load_estimator(stage2_checkpoint, "cpu"), est_o)
    assert load_estimator(stage2_checkpoint, "cpu", "onnx", stage2=False).stage2 is None


def test_export_no_stage2(stage2_checkpoint, tmp_path):
    from so3pose.export import export_run

    written = export_run(stage2_checkpoint, tmp_path / "m.onnx", SIZE, stage2=False)
    assert written == [tmp_path / "m.onnx"] and not (tmp_path / "m.stage2.onnx").exists()


def test_stage2_draws_reach_both_backends(stage2_checkpoint):
    """``--stage2-draws``: set on the crop stage of either backend, the same poses from both (the
    exported crop network takes the larger batch), a bad count a one-line error."""
    from so3pose.runtime_onnx import load_estimator

    est_t = load_estimator(stage2_checkpoint, "cpu", stage2_draws=3)
    est_o = load_estimator(stage2_checkpoint, "cpu", "onnx", threads=1, stage2_draws=3)
    assert est_t.stage2.draws == est_o.stage2.draws == 3
    _same_poses(est_t, est_o)
    assert load_estimator(stage2_checkpoint, "cpu").stage2.draws == 1
    with pytest.raises(So3poseError, match="--stage2-draws must be >= 1"):
        load_estimator(stage2_checkpoint, "cpu", stage2_draws=0)


def test_compile_switches_both_stages_and_not_onnx(stage2_checkpoint):
    from so3pose.runtime_onnx import load_estimator

    est = load_estimator(stage2_checkpoint, "cpu", compile=True)
    switched = [m for n in (est.model, est.stage2.net) for m in n.modules()
                if getattr(m, "compiled_edges", False)]  # fmt: skip
    assert switched and len(switched) == len(
        [
            m
            for n in (est.model, est.stage2.net)
            for m in n.modules()
            if hasattr(m, "compiled_edges")
        ]
    )
    with pytest.raises(So3poseError, match="--compile compiles the torch network"):
        load_estimator(stage2_checkpoint, "cpu", "onnx", compile=True)
