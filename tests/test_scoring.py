"""Tests of so3pose.scoring and ``so3pose score`` on a tiny BOP fixture (and real LM-O models)."""

import json
import os

import numpy as np
import pytest
from scoring_fixture import gt_as_estimates, write_bop_fixture, write_camera_json, write_gt_scenes

from so3pose import metrics, scoring
from so3pose.cli import main
from so3pose.data import bop
from so3pose.errors import So3poseError

ADD_KEYS = ("add_auc", "adds_auc", "add_s_auc", "add_s_01d")


@pytest.fixture
def ds(tmp_path):
    return write_bop_fixture(tmp_path / "ds")


def _shifted(ests, shift_by_obj):
    out = []
    for e in ests:
        out.append(bop.PoseEstimate(e.scene_id, e.im_id, e.obj_id, e.score, e.R.copy(),
                                    e.t + shift_by_obj[e.obj_id], e.time))  # fmt: skip
    return out


def _assert_perfect(report, n_expected=None):
    assert set(report) == {"per_object", "mean", "all", "bop19"}
    for row in [*report["per_object"].values(), report["mean"]]:
        assert set(row) == set(scoring.OBJECT_KEYS)
        for k in ADD_KEYS + ("mssd_recall", "mspd_recall"):
            assert row[k] == pytest.approx(100.0, abs=1e-9), k
    assert set(report["all"]) == set(ADD_KEYS)
    for k in ADD_KEYS:
        assert report["all"][k] == pytest.approx(100.0, abs=1e-9)
    assert report["bop19"] == {"AR_MSSD": pytest.approx(1.0), "AR_MSPD": pytest.approx(1.0)}
    if n_expected is not None:
        assert {k: r["n"] for k, r in report["per_object"].items()} == n_expected


def test_ground_truth_scores_100(ds, tmp_path):
    bop.write_results_csv(tmp_path / "gt.csv", gt_as_estimates(ds["gt"]))
    ests = bop.read_results_csv(tmp_path / "gt.csv")
    report = scoring.score_estimates(ds["root"], "test", ests)
    # targets: box x4 (two in image (1,1)), cylinder x2 (the 5%-visible one is not a target)
    _assert_perfect(report, {"1": 4, "2": 2})
    assert report["mean"]["n"] == 6
    _assert_perfect(scoring.score_estimates(ds["root"], "test", ests, symmetric_ids=[]))
    # without a targets file every GT instance is a target (here 7)
    os.remove(ds["targets_path"])
    _assert_perfect(scoring.score_estimates(ds["root"], "test", ests), {"1": 4, "2": 3})


def test_missing_estimate_is_a_failure(ds):
    ests = [e for e in gt_as_estimates(ds["gt"]) if (e.scene_id, e.im_id, e.obj_id) != (2, 0, 2)]
    report = scoring.score_estimates(ds["root"], "test", ests)
    cyl = report["per_object"]["2"]
    assert cyl["n"] == 2
    for k in ADD_KEYS + ("mssd_recall", "mspd_recall"):
        assert cyl[k] == pytest.approx(50.0)
    assert report["all"]["add_s_auc"] == pytest.approx(100 * 5 / 6)
    assert report["bop19"]["AR_MSSD"] == pytest.approx(5 / 6)
    empty = scoring.score_estimates(ds["root"], "test", [])
    assert empty["bop19"] == {"AR_MSSD": 0.0, "AR_MSPD": 0.0}
    assert empty["all"]["add_auc"] == 0.0 and empty["per_object"]["1"]["n"] == 4


def test_errors_are_those_the_report_is_computed_from(ds, rng):
    ests = gt_as_estimates(ds["gt"])
    for e in ests[::2]:  # move every other estimate by a few mm, drop one
        e.t[:] = e.t + rng.normal(scale=0.004, size=3)
    ests = ests[1:]
    report, errors = scoring.score_estimates_with_errors(ds["root"], "test", ests)
    assert report == scoring.score_estimates(ds["root"], "test", ests)
    assert {k: len(v) for k, v in errors.items()} == {"ADD": 6, "ADD-S": 6, "ADD(-S)": 6}
    assert np.isinf(errors["ADD"]).sum() == 1
    assert report["all"]["add_auc"] == pytest.approx(metrics.auc_vocap(errors["ADD"]))
    assert report["all"]["adds_auc"] == pytest.approx(metrics.auc_vocap(errors["ADD-S"]))
    assert report["all"]["add_s_auc"] == pytest.approx(metrics.auc_vocap(errors["ADD(-S)"]))
    assert report["all"]["add_s_auc"] < 100.0


def test_translation_shift_analytic(ds):
    """A shift of 0.12 x diameter: MSSD = shift, so 8 of the 10 MSSD thresholds pass."""
    infos = ds["models_info"]
    ests = gt_as_estimates(ds["gt"])
    shift = {o: np.array([0.12 * infos[o].diameter, 0, 0]) for o in infos}
    report = scoring.score_estimates(ds["root"], "test", _shifted(ests, shift), symmetric_ids=[])
    for key, row in report["per_object"].items():
        assert row["mssd_recall"] == pytest.approx(80.0)
        assert row["add_s_01d"] == 0.0  # ADD = 0.12 d, not < 0.1 d
        exact = 100 * (0.1 - 0.12 * infos[int(key)].diameter) / 0.1  # area under the step curve
        assert exact - 1e-9 <= row["add_auc"] <= exact + 100 / row["n"] + 1e-9
    assert report["bop19"]["AR_MSSD"] == pytest.approx(0.8)
    shift = {o: np.array([0.0, 0.08 * infos[o].diameter, 0]) for o in infos}
    report = scoring.score_estimates(ds["root"], "test", _shifted(ests, shift), symmetric_ids=[])
    assert report["all"]["add_s_01d"] == pytest.approx(100.0)
    assert report["bop19"]["AR_MSSD"] == pytest.approx(0.9)  # only 0.05 d fails


@pytest.mark.parametrize("width", [640, 1280])
def test_mspd_recall_matches_reference_and_scales_with_width(ds, width):
    write_camera_json(ds["root"], width=width)
    ests = gt_as_estimates(ds["gt"])
    shift = {1: np.array([0.02, 0.0, 0.0]), 2: np.array([0.0, 0.025, 0.01])}
    report = scoring.score_estimates(ds["root"], "test", _shifted(ests, shift))
    # reference: one MSPD error per target instance (shifts are far below instance spacing)
    errs = []
    models = ds["root"] / "models"
    for t in ds["targets"]:
        pts = bop.load_model(models, t.obj_id).vertices
        syms = metrics.symmetry_transforms(ds["models_info"][t.obj_id])
        for g in ds["gt"][(t.scene_id, t.im_id)]:
            if g.obj_id == t.obj_id:
                e = metrics.mspd(g.R, g.t + shift[t.obj_id], g.R, g.t, pts, ds["K"], syms)
                errs.append(e * 640 / width)
    errs = np.array(errs)
    expected = np.mean([np.mean(errs < th) for th in range(5, 51, 5)])
    assert 0.0 < expected < 1.0
    assert report["bop19"]["AR_MSPD"] == pytest.approx(expected)


def test_top_k_estimates_and_valid_instances(tmp_path):
    """Only the k best-scored estimates count; they match only the k most visible instances."""
    root = tmp_path / "ds"
    write_bop_fixture(root)
    gt, _ = write_gt_scenes(root, {(1, 0): [(1, 0.6), (1, 0.8), (2, 0.5)]})
    targets = [bop.Target(1, 0, 1, 1), bop.Target(1, 0, 2, 1)]
    bop.write_targets(root / "t.json", targets)
    g_low, g_high, g_cyl = gt[(1, 0)]

    def est(g, score, obj_id=1):
        return bop.PoseEstimate(1, 0, obj_id, score, g.R, g.t, 0.1)

    def score(ests):
        r = scoring.score_estimates(root, "test", ests, targets_path=root / "t.json")
        return r["per_object"]["1"]

    cyl = est(g_cyl, 1.0, 2)
    assert score([est(g_high, 0.9), est(g_low, 0.5), cyl])["mssd_recall"] == 100.0
    # the top estimate is the less visible (non-target) instance: the right one is not considered
    row = score([est(g_high, 0.5), est(g_low, 0.9), cyl])
    assert row["mssd_recall"] == 0.0 and row["mspd_recall"] == 0.0 and row["n"] == 1
    assert row["add_s_01d"] == 0.0
    # duplicates: one target instance, still n = 1
    row = score([est(g_high, 0.9), est(g_high, 0.9), cyl])
    assert row["n"] == 1 and row["mssd_recall"] == 100.0


def test_real_lmo_models_ground_truth(tmp_path, shared_data):
    lmo = shared_data / "lmo_models"
    root = tmp_path / "lmo"
    root.mkdir()
    (root / "models_eval").symlink_to(lmo / "models_eval", target_is_directory=True)
    write_camera_json(root)
    scenes = {(2, 3): [(1, 0.9), (10, 0.5), (11, 0.7)], (2, 4): [(5, 0.8), (10, 0.95), (12, 0.2)]}
    gt, _ = write_gt_scenes(root, scenes, seed=3)
    bop.write_results_csv(tmp_path / "gt.csv", gt_as_estimates(gt))  # through the CSV (mm)
    report = scoring.score_estimates(root, "test", bop.read_results_csv(tmp_path / "gt.csv"))
    _assert_perfect(report, {"1": 1, "5": 1, "10": 2, "11": 1, "12": 1})
    assert scoring.symmetric_ids_of(root) == [10, 11]
    table = scoring.format_table(report, scoring.symmetric_ids_of(root))
    assert "10*" in table and "11*" in table and "01 " in table and "01*" not in table


def test_missing_dataset_files_are_named(ds):
    ests = gt_as_estimates(ds["gt"])
    info = bop.scene_dir(ds["root"], "test", 2) / "scene_gt_info.json"
    info.unlink()
    with pytest.raises(So3poseError, match="scene_gt_info.json: file not found"):
        scoring.score_estimates(ds["root"], "test", ests)
    with pytest.raises(So3poseError, match="split folder not found"):
        scoring.score_estimates(ds["root"], "val", ests)
    (ds["root"] / "models" / "models_info.json").unlink()
    with pytest.raises(So3poseError, match="models_info.json"):
        scoring.score_estimates(ds["root"], "test", ests)


def test_cli_score_end_to_end(ds, tmp_path, capsys):
    res = tmp_path / "res.csv"
    bop.write_results_csv(res, gt_as_estimates(ds["gt"]))
    out = tmp_path / "out" / "report.json"
    rc = main(["score", "--dataset", str(ds["root"]), "--split", "test", "--results", str(res),
               "--targets", str(ds["targets_path"]), "--out", str(out)])  # fmt: skip
    assert rc == 0
    _assert_perfect(json.loads(out.read_text()))
    text = capsys.readouterr().out
    assert "Mean" in text and "All" in text and "01*" in text and "02*" in text
    rc = main(["score", "--dataset", str(ds["root"]), "--results", str(res),
               "--symmetric-ids", "2", "--out", str(out)])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "02*" in text and "01*" not in text


def test_cli_score_bad_input_one_line(ds, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n1,0,1,0.5,1 0 0 0 1 0 0 0 1,1 2 3\n")
    out = tmp_path / "report.json"
    rc = main(["score", "--dataset", str(ds["root"]), "--results", str(bad), "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"{bad}:2" in err
    assert not out.exists()
    rc = main(["score", "--dataset", str(ds["root"]), "--results", str(bad),
               "--symmetric-ids", "1,x"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--symmetric-ids" in err
    rc = main(["score", "--dataset", str(tmp_path / "nope"), "--results", str(bad)])
    assert rc == 2
    assert "nope" in capsys.readouterr().err


def test_repeated_targets_count_once_and_gt_info_mismatch(ds, tmp_path):
    ests = gt_as_estimates(ds["gt"])
    bop.write_targets(tmp_path / "t.json", ds["targets"] + ds["targets"][:2])
    report = scoring.score_estimates(ds["root"], "test", ests, targets_path=tmp_path / "t.json")
    _assert_perfect(report, {"1": 4, "2": 2})
    path = bop.scene_dir(ds["root"], "test", 1) / "scene_gt_info.json"
    info = bop.load_scene_gt_info(path)
    info[1] = info[1][:2]
    bop.write_scene_gt_info(path, info)
    with pytest.raises(So3poseError, match="image 1 has 2 entries"):
        scoring.score_estimates(ds["root"], "test", ests)


def _perturb_scene_gt(root, rng, eps=1e-4):
    """Rewrite every scene_gt.json with rotations orthonormal only to ~eps (as real BOP GT);
    returns the ground truth as read back from the files."""
    gt = {}
    for sid in bop.scene_ids(root, "test"):
        path = bop.scene_dir(root, "test", sid) / "scene_gt.json"
        scene = bop.load_scene_gt(path)
        for insts in scene.values():
            for g in insts:
                g.R = g.R + rng.uniform(-eps, eps, size=(3, 3))
        bop.write_scene_gt(path, scene)
        gt.update({(sid, i): v for i, v in bop.load_scene_gt(path).items()})
    return gt


@pytest.mark.parametrize("models_eval", [False, True])
def test_ground_truth_not_quite_orthonormal_scores_exactly_100(tmp_path, rng, models_eval):
    ds = write_bop_fixture(tmp_path / "ds", models_eval=models_eval)
    gt = _perturb_scene_gt(ds["root"], rng)
    bop.write_results_csv(tmp_path / "gt.csv", gt_as_estimates(gt))
    ests = bop.read_results_csv(tmp_path / "gt.csv")
    for sym in (None, [], [1, 2]):
        report = scoring.score_estimates(ds["root"], "test", ests, symmetric_ids=sym)
        for row in [*report["per_object"].values(), report["mean"], report["all"]]:
            for k in ("add_auc", "adds_auc", "add_s_auc"):
                assert row[k] == 100.0, (sym, k, row[k])
        _, errors = scoring.score_estimates_with_errors(ds["root"], "test", ests)
        assert np.all(errors["ADD-S"] <= errors["ADD"])


def _score_cli(ds, res, out, capsys):
    rc = main(["score", "--dataset", str(ds["root"]), "--results", str(res), "--out", str(out)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err.strip()


GOOD_ROW = "1,0,1,0.5,1 0 0 0 1 0 0 0 1,1 2 500,0.1"
HEADER = "scene_id,im_id,obj_id,score,R,t,time"


@pytest.mark.parametrize(
    "text, needles",
    [
        ("scene_id,im_id\n1,0\n", [":1", "obj_id, score, R, t, time"]),
        ("scene_id,im_id,obj_id,score,R,time\n" + GOOD_ROW[:-4] + ",0.1\n", [":1", "column t "]),
        (f"{HEADER}\n{GOOD_ROW}\n1,0,2,0.5,1 0 0 0 1 0 0,1 2 3,0.1\n", [":3", "R must hold 9"]),
        (f"{HEADER}\n{GOOD_ROW}\n\n1,0,2,0.5,1 0 0 0 1 0 0 0 1,1 2,0\n", [":4", "t must hold 3"]),
        (f"{GOOD_ROW}\n1,0,2,0.5,1 0 0 0 1 0 0 0 1,1 two 3,0\n", [":2", "t is not numeric"]),
    ],
)
def test_cli_score_malformed_results_one_line_and_nothing_written(
    ds, tmp_path, capsys, text, needles
):
    res, out = tmp_path / "res.csv", tmp_path / "out" / "report.json"
    res.write_text(text)
    rc, printed, err = _score_cli(ds, res, out, capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and str(res) in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not out.exists() and not out.parent.exists() and "Mean" not in printed


def test_results_columns_any_order(tmp_path):
    ests = gt_as_estimates(write_bop_fixture(tmp_path / "ds")["gt"])
    path = tmp_path / "res.csv"
    bop.write_results_csv(path, ests)
    lines = path.read_text().splitlines()
    order = [6, 5, 4, 3, 2, 1, 0]  # reversed, plus a column that is not BOP's
    moved = [",".join([line.split(",")[k] for k in order] + [x]) for line, x in
             zip(lines, ["note"] + ["n"] * (len(lines) - 1), strict=True)]  # fmt: skip
    path.write_text("\n".join(moved) + "\n")
    back = bop.read_results_csv(path)
    for a, b in zip(back, ests, strict=True):
        assert (a.scene_id, a.im_id, a.obj_id, a.score) == (b.scene_id, b.im_id, b.obj_id, b.score)
        assert (a.R == b.R).all() and np.allclose(a.t, b.t, rtol=1e-15)
    path.write_text(moved[0] + "\n" + moved[1] + ",extra\n")
    with pytest.raises(So3poseError, match=r":2: expected 8 comma-separated columns \(as the"):
        bop.read_results_csv(path)


def _other_split_estimates(ds):
    """The ground truth of the fixture, but of other scenes (as results of another split)."""
    ests = gt_as_estimates(ds["gt"])
    for e in ests:
        e.scene_id += 10
    return ests


def test_cli_score_results_that_match_no_target(ds, tmp_path, capsys):
    res, out = tmp_path / "res.csv", tmp_path / "report.json"
    bop.write_results_csv(res, _other_split_estimates(ds))
    rc, printed, err = _score_cli(ds, res, out, capsys)
    assert rc == 2 and len(err.splitlines()) == 1
    assert "0 of the 7 rows" in err and str(res) in err and "(5 targets;" in err, err
    assert "scene 11 image 0 object 1" in err
    assert not out.exists() and "Mean" not in printed


def test_cli_score_warns_when_under_half_match(ds, tmp_path, capsys):
    res, out = tmp_path / "res.csv", tmp_path / "report.json"
    good = [e for e in gt_as_estimates(ds["gt"]) if (e.scene_id, e.im_id) == (2, 0)]
    bop.write_results_csv(res, good + _other_split_estimates(ds))  # 2 (1 a target) + 7 rows
    rc, printed, err = _score_cli(ds, res, out, capsys)
    assert rc == 0 and out.exists() and "Mean" in printed
    assert len(err.splitlines()) == 1 and err.startswith("warning: only 2 of the 9 rows"), err
    # half or more matching: no warning
    bop.write_results_csv(res, gt_as_estimates(ds["gt"]))
    rc, printed, err = _score_cli(ds, res, out, capsys)
    assert rc == 0 and err == ""
    assert scoring.check_matches([], ds["targets"]) is None


def test_real_lmo_ground_truth_not_quite_orthonormal_scores_exactly_100(tmp_path, shared_data, rng):
    # Real models (thousands of vertices), rotations orthonormal to ~1e-4 as real BOP GT:
    # the case where ADD-S AUC came out 99.77-99.92 while ADD was 100.
    root = tmp_path / "lmo"
    root.mkdir()
    models = shared_data / "lmo_models" / "models_eval"
    (root / "models_eval").symlink_to(models, target_is_directory=True)
    write_camera_json(root)
    objs = sorted(bop.load_models_info(models / "models_info.json"))
    scenes = {(2, i): [(o, 0.9)] for i, o in enumerate(objs)}
    write_gt_scenes(root, scenes, seed=5)
    gt = _perturb_scene_gt(root, rng)
    bop.write_results_csv(tmp_path / "gt.csv", gt_as_estimates(gt))
    ests = bop.read_results_csv(tmp_path / "gt.csv")
    report = scoring.score_estimates(root, "test", ests, symmetric_ids=objs)  # ADD-S everywhere
    assert sorted(int(k) for k in report["per_object"]) == objs
    for row in [*report["per_object"].values(), report["mean"], report["all"]]:
        for k in ("add_auc", "adds_auc", "add_s_auc"):
            assert row[k] == 100.0, (k, row[k])
