"""``so3pose demo``: plumbing on a tiny configuration (2 test images, a tiny model).

The accuracy of the shipped checkpoint is measured by ``benchmarks/study_demo.py`` (numbers in
docs/accuracy.md), not here.
"""

import json

import pytest
import torch

from so3pose.cli import main
from so3pose.engine import demo
from so3pose.testing import TINY_MODEL, tiny_model_args

TINY = TINY_MODEL
TINY_ARGS = tiny_model_args()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny model trained 2 steps on 3 demo renders."""
    from so3pose.data.synth import SynthConfig, synthesize

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("demo_tiny")
    ds, run = root / "ds", root / "run"
    synthesize("demo", ds, SynthConfig(split="train", n_images=3, height=60, width=80, seed=0),
               progress=False)  # fmt: skip
    argv = ["train", "--data", str(ds), "--out", str(run), "--steps", "2", "--batch-size", "2",
            "--points", "256", "--device", "cpu", "--workers", "0", *TINY_ARGS]  # fmt: skip
    assert main(argv) == 0
    return run


def _table_rows(text: str) -> dict[str, list[float]]:
    rows = {}
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] in ("Mean", "All"):
            rows[parts[0]] = [float(x) for x in parts[1:]]
    return rows


def test_demo_with_checkpoint_prints_table_and_reuses_renders(tiny_run, tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--test-images", "2", "--checkpoint", str(tiny_run),
            "--device", "cpu", "--overlays", "1"]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "rendered 2 test images" in text
    assert "network + ICP" in text and "network + search" in text
    rows = _table_rows(text)
    assert set(rows) == {"Mean", "All"} and len(rows["All"]) == 10  # n + 3 modes x 3 numbers
    assert all(0.0 <= v <= 100.0 for v in rows["All"][1:])
    ev = out / "eval" / "checkpoint"
    for shift, mode in enumerate(demo.MODES):
        report = json.loads((ev / mode / "report.json").read_text())
        assert set(report) == {"per_object", "mean", "all", "bop19"}
        assert (ev / mode / "accuracy.png").is_file()
        assert (ev / mode / "so3pose_data-test.csv").is_file()
        # the printed table holds the report's numbers
        for key, col in (("adds_auc", 0), ("add_s_auc", 1), ("add_s_01d", 2)):
            printed = rows["All"][1 + col + 3 * shift]
            assert printed == pytest.approx(report["all"][key], abs=0.006)
    assert list((ev / "no_icp" / "overlays").glob("*.png"))
    assert (out / "data" / "test" / demo.MARKER).is_file()

    assert main(argv) == 0  # second run: renders reused (marker), same numbers
    text2 = capsys.readouterr().out
    assert "reusing 2 test images" in text2
    assert _table_rows(text2) == rows


def test_demo_without_shipped_checkpoint_says_so_in_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(demo, "shipped_checkpoint", lambda: None)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--test-images", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--train-minutes" in err
    assert not out.exists()  # nothing rendered before the message


def test_demo_train_minutes_trains_then_evaluates(tmp_path, monkeypatch, capsys):
    torch.set_num_threads(1)
    monkeypatch.setitem(demo.TRAIN_RECIPE, "model_overrides", TINY)
    monkeypatch.setitem(demo.TRAIN_RECIPE, "n_points", 256)
    monkeypatch.setitem(demo.TRAIN_RECIPE, "workers", 0)
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--test-images", "1", "--train-minutes", "0.01",
            "--train-images", "2", "--device", "cpu", "--overlays", "0"]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    run = out / "runs" / "small_0.01min"
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["step"] >= 1 and ckpt["model_name"] == "small"
    assert (run / demo.MARKER).is_file() and (out / "data" / "train" / demo.MARKER).is_file()
    assert "All" in text
    assert main(argv) == 0  # finished run reused, not trained again
    again = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert again["step"] == ckpt["step"]


def test_split_marker_records_settings(tmp_path):
    spec = demo.SplitSpec("test", 1, seed=3, height=40, width=48, objects_per_image=(1, 2))
    assert demo.ensure_split(tmp_path, spec, progress=False) is False
    assert demo.ensure_split(tmp_path, spec, progress=False) is True
    spec.n_images = 2  # other settings: rendered again (the first image is kept by synth)
    assert demo.ensure_split(tmp_path, spec, progress=False) is False
    assert len(list((tmp_path / "test" / "000000" / "rgb").glob("*.png"))) == 2
    (tmp_path / "test" / demo.MARKER).write_text("{broken")
    assert demo.ensure_split(tmp_path, spec, progress=False) is False


def test_split_marker_of_default_occlusion_is_the_one_written_before_it():
    # the marker of a split rendered before n_distractors / occluders existed (version 2)
    before = {"version": 2, "split": "test", "n_images": 200, "seed": 1, "height": 240,
              "width": 320, "objects_per_image": [3, 5], "noise": True, "rotations": "uniform",
              "distance": [0.35, 0.8], "objects": "demo", "distractors": None}  # fmt: skip
    spec = demo.SplitSpec("test", 200, seed=1)
    assert json.loads(json.dumps(demo._stamp(spec))) == before
    tight = demo._stamp(demo.SplitSpec("test", 200, seed=1, n_distractors=(2, 4), occluders=(1, 2)))
    assert tight["n_distractors"] == (2, 4) and tight["occluders"] == (1, 2)
    photo = demo._stamp(demo.SplitSpec("test", 200, seed=1, appearance="photo", placement="desk"))
    assert photo["appearance"] == "photo" and photo["placement"] == "desk"
    sensor = demo._stamp(demo.SplitSpec("test", 200, seed=1, sensor="structured-light"))
    assert sensor["sensor"] == "structured-light" and "sensor" not in demo._stamp(spec)
    high = demo._stamp(demo.SplitSpec("test", 200, seed=1, elevation=(5.0, 90.0)))
    assert high["elevation"] == (5.0, 90.0) and "elevation" not in demo._stamp(spec)


def test_split_sensor_and_elevation_reach_the_renderer(tmp_path, monkeypatch):
    import so3pose.data.synth as synth

    seen = []

    def synthesize(objects, out, cfg, **kw):
        seen.append(cfg)
        (out / cfg.split).mkdir(parents=True)

    monkeypatch.setattr(synth, "synthesize", synthesize)
    spec = demo.SplitSpec(
        "test", 1, seed=3, height=40, width=48, sensor="structured-light", elevation=(5, 90)
    )
    demo.ensure_split(tmp_path, spec, progress=False)
    assert [(c.sensor, c.elevation) for c in seen] == [("structured-light", (5, 90))]


def test_format_demo_table_places_numbers():
    def rep(base):
        r = {"n": 3, "adds_auc": base, "add_s_auc": base + 1, "add_s_01d": base + 2}
        return {"per_object": {"1": r, "4": r}, "mean": r, "all": r}

    reports = {"search": rep(70.0), "no_icp": rep(10.0), "icp": rep(50.0)}
    text = demo.format_demo_table(reports, [1], {1: "bottle"})
    lines = text.splitlines()
    row = next(line for line in lines if line.startswith("01 bottle*"))
    assert [float(x) for x in row.split()[2:]] == [3, 10, 11, 12, 50, 51, 52, 70, 71, 72]
    assert lines[0].split() == ["network", "network", "+", "ICP", "network", "+", "search"]
    two = demo.format_demo_table({"no_icp": rep(10.0), "icp": rep(50.0)}, [1], {1: "bottle"})
    row = next(line for line in two.splitlines() if line.startswith("01 bottle*"))
    assert [float(x) for x in row.split()[2:]] == [3, 10, 11, 12, 50, 51, 52]
    assert any(line.startswith("04") and "*" not in line for line in lines)


def test_shipped_checkpoint_is_small_and_loads_weights_only():
    path = demo.shipped_checkpoint()
    if path is None:
        pytest.skip("no shipped checkpoint in this checkout")
    assert path.stat().st_size <= 10 * 1024 * 1024
    ckpt = torch.load(path, weights_only=True)
    assert ckpt.get("optimizer") is None and ckpt["model_name"] == "small"
    from so3pose import Estimator

    est = Estimator.from_checkpoint(path, device="cpu")
    assert est.obj_ids == [1, 2, 3, 4, 5, 6]


def test_demo_with_shipped_checkpoint(tmp_path, capsys):
    if demo.shipped_checkpoint() is None:
        pytest.skip("no shipped checkpoint in this checkout")
    torch.set_num_threads(1)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--test-images", "1", "--overlays", "0",
                 "--device", "cpu"]) == 0  # fmt: skip
    assert "All" in capsys.readouterr().out
    assert (out / "eval" / "shipped" / "icp" / "report.json").is_file()
