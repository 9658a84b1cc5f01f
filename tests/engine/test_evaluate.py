"""``so3pose evaluate``: outputs, oracle mode, errors."""

import json
from pathlib import Path

import pytest

from so3pose.cli import main
from so3pose.data import bop
from so3pose.geometry import is_rotation_matrix

REPORT_KEYS = {"per_object", "mean", "all", "bop19"}


@pytest.fixture(scope="module")
def oracle_eval(trained_run, tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("oracle")
    argv = ["evaluate", "--run", str(trained_run), "--dataset", str(tiny_dataset), "--split",
            "test", "--oracle", "--out", str(out), "--device", "cpu"]  # fmt: skip
    assert main(argv) == 0
    return out


def test_network_evaluation_writes_everything(trained_run, tiny_dataset, tmp_path, capsys):
    out = tmp_path / "ev"
    argv = ["evaluate", "--run", str(trained_run), "--dataset", str(tiny_dataset), "--split",
            "test", "--out", str(out), "--device", "cpu", "--overlays", "1"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "ADD(-S)" in printed and "Mean" in printed
    csv = out / f"so3pose_{tiny_dataset.name}-test.csv"
    ests = bop.read_results_csv(csv)  # valid BOP CSV (rotations checked by the reader)
    assert all(e.time > 0 for e in ests)
    report = json.loads((out / "report.json").read_text())
    assert set(report) == REPORT_KEYS
    assert (out / "accuracy.png").stat().st_size > 1000
    assert len(list((out / "overlays").glob("*.png"))) == 1
    assert (out / "table.txt").read_text().strip() in printed


def test_oracle_scores_perfectly(oracle_eval):
    # GT labels and offsets through voting + fitting: every posed instance is exact.
    report = json.loads((oracle_eval / "report.json").read_text())
    assert report["all"]["add_s_01d"] == pytest.approx(100.0)
    assert report["bop19"]["AR_MSSD"] == pytest.approx(1.0)
    ests = bop.read_results_csv(next(oracle_eval.glob("*.csv")))
    assert ests and all(is_rotation_matrix(e.R) for e in ests)


def test_bad_inputs_are_one_line(trained_run, tiny_dataset, tmp_path, capsys):
    base = ["evaluate", "--run", str(trained_run), "--out", str(tmp_path / "o"), "--device", "cpu"]
    cases = [
        (["--dataset", str(tmp_path / "none")], "none"),
        (["--dataset", str(tiny_dataset), "--split", "val"], "val"),
        (["--dataset", str(tiny_dataset), "--targets", str(tmp_path / "t.json")], "t.json"),
    ]
    for extra, needle in cases:
        assert main(base + extra) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err


def test_modes_in_one_pass_match_separate_runs(trained_run, tiny_dataset, tmp_path, capsys):
    from so3pose.config import EvalConfig
    from so3pose.engine.evaluate import evaluate, evaluate_modes

    cfg = EvalConfig(run=str(trained_run), dataset=str(tiny_dataset), out=str(tmp_path / "all"),
                     device="cpu", n_overlays=0)  # fmt: skip
    modes = {"no_icp": {}, "icp": {"icp": True}, "search": {"search": True}}
    together = evaluate_modes(cfg, modes)
    assert set(together) == set(modes)
    for name, flags in modes.items():
        alone_cfg = EvalConfig(run=cfg.run, dataset=cfg.dataset, out=str(tmp_path / name),
                               device="cpu", n_overlays=0, **flags)  # fmt: skip
        alone = evaluate(alone_cfg)
        assert together[name] == alone
        csv = f"so3pose_{tiny_dataset.name}-test.csv"
        a = bop.read_results_csv(tmp_path / "all" / name / csv)
        b = bop.read_results_csv(tmp_path / name / csv)
        assert [(e.obj_id, e.score) for e in a] == [(e.obj_id, e.score) for e in b]
        for x, y in zip(a, b, strict=True):
            assert (x.R == y.R).all() and (x.t == y.t).all()
        saved = json.loads((tmp_path / "all" / name / "eval_config.json").read_text())
        assert saved["icp"] == flags.get("icp", False)
        assert saved["search"] == flags.get("search", False)
    capsys.readouterr()


def _copy_without_masks(tiny_dataset, dst):
    """A copy of the tiny dataset whose test split has no ``mask_visib/`` (as real test data
    recorded with a marker board or a motion-capture rig)."""
    import shutil

    shutil.copytree(tiny_dataset, dst)
    dirs = sorted((dst / "test").glob("*/mask_visib"))
    assert dirs
    for d in dirs:
        shutil.rmtree(d)
    return dst, dirs


def _rows(csv):
    return [(e.scene_id, e.im_id, e.obj_id, e.score, e.R.tolist(), e.t.tolist())
            for e in bop.read_results_csv(csv)]  # fmt: skip


def test_split_without_masks_evaluates_and_scores_the_same(
    trained_run, tiny_dataset, tmp_path, capsys
):
    nomask, mask_dirs = _copy_without_masks(tiny_dataset, tmp_path / "nomask")
    csv = f"so3pose_{tiny_dataset.name}-test.csv"
    reports = {}
    for name, root in (("masks", tiny_dataset), ("nomask", nomask)):
        out = tmp_path / name
        argv = ["evaluate", "--run", str(trained_run), "--dataset", str(root), "--split", "test",
                "--out", str(out), "--device", "cpu", "--overlays", "0"]  # fmt: skip
        assert main(argv) == 0
        printed = capsys.readouterr().out
        assert "(0 skipped)" in printed and "frames skipped" not in printed
        reports[name] = json.loads((out / "report.json").read_text())
    assert _rows(tmp_path / "masks" / csv) == _rows(tmp_path / "nomask" / csv.replace(
        tiny_dataset.name, "nomask"))  # fmt: skip
    assert reports["masks"] == reports["nomask"]
    # so3pose score on the split without masks gives the same report
    res = tmp_path / "nomask" / "so3pose_nomask-test.csv"
    assert main(["score", "--dataset", str(nomask), "--results", str(res), "--out",
                 str(tmp_path / "score.json")]) == 0  # fmt: skip
    assert json.loads((tmp_path / "score.json").read_text()) == reports["nomask"]
    capsys.readouterr()
    # --oracle needs the masks: one line naming the missing folder, nothing written
    out = tmp_path / "oracle"
    argv = ["evaluate", "--run", str(trained_run), "--dataset", str(nomask), "--split", "test",
            "--oracle", "--out", str(out), "--device", "cpu"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(mask_dirs[0]) in err and "--oracle" in err, err
    assert not out.exists()


def test_skipped_frames_say_why_once_per_kind(trained_run, tiny_dataset, tmp_path, capsys):
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    sdir = sorted((root / "test").glob("0*"))[0]
    masks = sorted((sdir / "mask_visib").glob("*.png"))
    first_im = masks[0].name.split("_")[0]
    for m in masks:
        if m.name.startswith(first_im):
            m.unlink()  # every mask of the first image
    out = tmp_path / "oracle"
    argv = ["evaluate", "--run", str(trained_run), "--dataset", str(root), "--split", "test",
            "--oracle", "--out", str(out), "--device", "cpu", "--overlays", "0"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "(1 skipped)" in printed
    lines = [ln for ln in printed.splitlines() if "skipped:" in ln]
    assert lines == [f"1 frame skipped: mask file not found (first: {masks[0]})"], lines
    # without --oracle no mask is read; a missing depth image is the reason then
    depth = sorted((sdir / "depth").glob("*.png"))
    for d in depth:
        d.unlink()
    argv = ["evaluate", "--run", str(trained_run), "--dataset", str(root), "--split", "test",
            "--out", str(tmp_path / "net"), "--device", "cpu", "--overlays", "0"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    lines = [ln for ln in printed.splitlines() if "skipped:" in ln]
    n = len(depth)
    assert lines == [f"{n} frame{'s' if n > 1 else ''} skipped: depth file not found "
                     f"(first: {depth[0]})"], lines  # fmt: skip


def test_score_pool_lets_its_workers_exit_before_leaving(monkeypatch):
    """The pool is closed and joined inside its ``with`` block: leaving the block terminates
    workers that are still alive, and the resource tracker then warns of leaked semaphores."""
    import multiprocessing

    from so3pose import scoring
    from so3pose.engine import evaluate as ev

    calls = []

    class FakePool:
        def __init__(self, n):
            calls.append(("start", n))

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            calls.append("terminate")

        def starmap(self, fn, args):
            return [fn(*a) for a in args]

        def close(self):
            calls.append("close")

        def join(self):
            calls.append("join")

    context = type("Context", (), {"Pool": FakePool})()
    monkeypatch.setattr(multiprocessing, "get_context", lambda method: context)
    monkeypatch.setattr(scoring, "score_estimates_with_errors", lambda *a: a[2])
    outs = [
        ev._ModeOutput(Path(f"m{i}"), False, False, Path(f"m{i}.csv"), [f"e{i}"]) for i in (0, 1)
    ]
    cfg = type("Cfg", (), {"jobs": 2, "dataset": ".", "split": "test"})()
    assert ev._score_modes(cfg, None, set(), outs) == [["e0"], ["e1"]]
    assert calls == [("start", 2), "close", "join", "terminate"]


def test_grey_feeds_the_network_flat_grey(trained_run, tiny_dataset, tmp_path, capsys):
    import cv2
    import numpy as np

    def flat_share(grey: bool) -> float:
        """Share of the first overlay's pixels in its most common colour, when that is a grey.

        The overlay is drawn on the network's input image (dimmed), so a flat grey input
        leaves one colour on all pixels but the drawn models."""
        out = tmp_path / f"grey_{grey}"
        argv = ["evaluate", "--run", str(trained_run), "--dataset", str(tiny_dataset),
                "--split", "test", "--out", str(out), "--device", "cpu", "--overlays", "1",
                *(["--grey"] if grey else [])]  # fmt: skip
        assert main(argv) == 0
        assert json.loads((out / "eval_config.json").read_text())["grey"] is grey
        img = cv2.imread(str(next((out / "overlays").glob("*.png"))))
        colours, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
        top = colours[np.argmax(counts)]
        return float(counts.max() / counts.sum()) if (top == top[0]).all() else 0.0

    assert flat_share(grey=True) > 0.5
    assert flat_share(grey=False) < 0.2
    capsys.readouterr()
