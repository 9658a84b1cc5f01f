"""``so3pose evaluate``: outputs, oracle mode, errors."""

import json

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
