"""End to end on CPU: render a tiny dataset, train 2 steps, evaluate, predict (DESIGN §6)."""

import json
import os

import numpy as np
import torch

from so3pose.cli import main
from so3pose.data import bop
from so3pose.data.synth import SynthConfig, synthesize
from so3pose.testing import tiny_model_args

TINY = tiny_model_args()


def test_synth_train_evaluate_predict(tmp_path, capsys):
    ds, run = tmp_path / "ds", tmp_path / "run"
    common = dict(height=64, width=80, objects_per_image=(1, 2), distance=(0.3, 0.4))
    synthesize("demo", ds, SynthConfig(split="train", n_images=3, seed=0, **common),
               progress=False)  # fmt: skip
    synthesize("demo", ds, SynthConfig(split="test", n_images=2, seed=1, **common),
               progress=False)  # fmt: skip

    assert main(["train", "--data", str(ds), "--out", str(run), "--steps", "2",
                 "--batch-size", "2", "--points", "512", "--device", "cpu", "--workers", "0",
                 *TINY]) == 0  # fmt: skip
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["step"] == 2

    ev = tmp_path / "eval"
    assert main(["evaluate", "--run", str(run), "--dataset", str(ds), "--split", "test",
                 "--out", str(ev), "--device", "cpu", "--overlays", "1"]) == 0  # fmt: skip
    assert "All" in capsys.readouterr().out
    bop.read_results_csv(ev / "so3pose_ds-test.csv")
    report = json.loads((ev / "report.json").read_text())
    assert set(report) == {"per_object", "mean", "all", "bop19"}
    assert (ev / "accuracy.png").is_file() and list((ev / "overlays").glob("*.png"))

    ev2 = tmp_path / "eval_points"
    assert main(["evaluate", "--run", str(run), "--dataset", str(ds), "--split", "test",
                 "--out", str(ev2), "--device", "cpu", "--points", "700"]) == 0  # fmt: skip
    assert json.loads((ev2 / "eval_config.json").read_text())["points"] == 700
    e3 = tmp_path / "e3"
    assert main(["evaluate", "--run", str(run), "--dataset", str(ds), "--split", "test",
                 "--out", str(e3), "--device", "cpu", "--points", "0"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "--points" in err and "Traceback" not in err and not e3.exists()

    # Frames over 2 processes: the same estimates (all but the per-image time) as in one.
    rows = {}
    for jobs in (1, 2):
        e = tmp_path / f"jobs{jobs}"
        assert main(["evaluate", "--run", str(run), "--dataset", str(ds), "--split", "test",
                     "--out", str(e), "--device", "cpu", "--overlays", "1", "--icp",
                     "--jobs", str(jobs)]) == 0  # fmt: skip
        rows[jobs] = [line.split(",")[:-1] for line in
                      (e / "so3pose_ds-test.csv").read_text().splitlines()]  # fmt: skip
        assert list((e / "overlays").glob("*.png"))
    assert len(rows[1]) > 1 and rows[1] == rows[2]
    # Several modes: their scores computed in 2 processes are those computed here.
    from so3pose.config import EvalConfig
    from so3pose.engine.evaluate import evaluate_modes

    modes = {"net": {}, "icp": {"icp": True}}
    reports = [evaluate_modes(EvalConfig(run=str(run), dataset=str(ds), out=str(tmp_path / f"m{j}"),
                                         device="cpu", n_overlays=0, jobs=j), modes)
               for j in (1, 2)]  # fmt: skip
    assert reports[0] == reports[1] and set(reports[0]) == {"net", "icp"}
    e0 = tmp_path / "jobs0"
    assert main(["evaluate", "--run", str(run), "--dataset", str(ds), "--split", "test",
                 "--out", str(e0), "--device", "cpu", "--jobs", "0"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "--jobs" in err and "Traceback" not in err and not e0.exists()

    scene = ds / "test" / "000000"
    cam = bop.load_scene_camera(scene / "scene_camera.json")[0]
    K = cam.K
    out = tmp_path / "poses.json"
    assert main(["predict", "--run", str(run), "--rgb", str(scene / "rgb" / "000000.png"),
                 "--depth", str(scene / "depth" / "000000.png"),
                 "--K", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
                 "--depth-scale", str(cam.depth_scale), "--out", str(out),
                 "--overlay", str(tmp_path / "overlay.png"), "--device", "cpu"]) == 0  # fmt: skip
    doc = json.loads(out.read_text())
    for p in doc["poses"]:
        R = np.array(p["R"])
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0
    assert (tmp_path / "overlay.png").stat().st_size > 0


def test_default_wait_policy_spins_only_on_an_idle_machine():
    from so3pose.cli import default_wait_policy

    assert default_wait_policy(load=0.2, cores=2) == "ACTIVE"
    assert default_wait_policy(load=1.0, cores=2) == "PASSIVE"
    assert default_wait_policy(load=7.9, cores=16) == "ACTIVE"
    assert default_wait_policy(load=9.0, cores=16) == "PASSIVE"
    assert default_wait_policy(load=0.0, cores=2, command="train") == "PASSIVE"
    assert default_wait_policy(load=0.0, cores=2, command="evaluate") == "ACTIVE"


def test_default_threads_use_every_core_only_on_an_idle_machine():
    from so3pose.cli import default_threads

    assert default_threads(load=0.2, cores=2) == 2
    assert default_threads(load=1.0, cores=2) == 1
    assert default_threads(load=3.0, cores=8) == 8
    assert default_threads(load=4.0, cores=8) == 1


def test_busy_cores_is_a_share_of_the_cores():
    from so3pose.cli import busy_cores

    busy = busy_cores(0.05)
    assert busy is None or 0.0 <= busy <= (os.cpu_count() or 1) + 1e-9
