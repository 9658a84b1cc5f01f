"""``so3pose train --stage 2``: the crop network trained, resumed and attached; one-line errors."""

import csv
import shutil

import pytest
import torch

from so3pose.cli import main

TINY_CROPS = ["--batch-size", "4", "--points", "32", "--store", "64", "--eval-every", "100"]


def stage2_argv(data, out, *extra: str) -> list[str]:
    """``so3pose train --stage 2`` arguments of a tiny run."""
    return ["train", "--stage", "2", "--data", str(data), "--out", str(out), *TINY_CROPS, *extra]


@pytest.fixture(scope="module")
def stage2_run(tiny_dataset, trained_run, tmp_path_factory):
    """A copy of ``trained_run`` (stage 1) with a stage 2 trained for 3 steps beside it."""
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("stage2") / "run"
    shutil.copytree(trained_run, run)
    assert main(stage2_argv(tiny_dataset, run, "--steps", "3")) == 0
    return run


def _curve(run) -> list[dict]:
    with (run / "stage2" / "curve.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_stage2_writes_state_curve_and_stage_file(stage2_run):
    state = torch.load(stage2_run / "stage2" / "checkpoint.pt", weights_only=True)
    assert state["step"] == 3 and state["candidate"] == "canon"
    assert state["obj_ids"] == [1, 2, 3, 4, 5, 6]
    assert [int(r["steps"]) for r in _curve(stage2_run)] == [0, 3]  # the start and the end
    doc = torch.load(stage2_run / "stage2.pt", weights_only=True)
    assert doc["kind"] == "so3pose-crop-stage" and len(doc["parts"]) == 1
    part = doc["parts"][0]
    assert part["name"] == "main" and part["n_points"] == 32
    for a, b in zip(state["net"].values(), part["net"].values(), strict=True):
        assert torch.equal(a, b)
    assert not list(stage2_run.glob("*.tmp")) and (stage2_run / "stage2" / "config.json").is_file()


def test_estimator_attaches_the_trained_stage(stage2_run):
    from so3pose.estimator import Estimator

    est = Estimator.from_checkpoint(stage2_run, device="cpu")
    assert est.stage2 is not None and est.stage2.candidate == "canon"
    assert est.stage2.n_points == 32 and est.stage2.obj_ids == est.obj_ids
    assert Estimator.from_checkpoint(stage2_run, device="cpu", stage2=False).stage2 is None


def test_resume_continues_the_step_count(stage2_run, tiny_dataset, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(stage2_run, run)
    before = torch.load(run / "stage2.pt", weights_only=True)["parts"][0]["net"]
    assert main(stage2_argv(tiny_dataset, run, "--steps", "5", "--resume")) == 0
    out = capsys.readouterr().out
    assert "resumed at step 3" in out and "step 5," in out
    assert torch.load(run / "stage2" / "checkpoint.pt", weights_only=True)["step"] == 5
    assert [int(r["steps"]) for r in _curve(run)] == [0, 3, 5]
    after = torch.load(run / "stage2.pt", weights_only=True)["parts"][0]["net"]
    assert any(not torch.equal(before[k], after[k]) for k in before)
    # a spent budget: nothing trained, a line says so
    assert main(stage2_argv(tiny_dataset, run, "--steps", "5", "--resume")) == 0
    assert "budget is spent at step 5" in capsys.readouterr().out


def _no_models(tmp_path, ds):
    (tmp_path / "empty").mkdir()
    return tmp_path / "empty"


def test_a_part_for_one_object_joins_the_stage_file(stage2_run, tiny_dataset, tmp_path):
    """``--obj-ids 1 --part one``: a second network in its own state folder; the stage file
    keeps the main one and gives object 1 to the new one."""
    from so3pose.estimator import Estimator
    from so3pose.stage2 import CropStages

    run = tmp_path / "run"
    shutil.copytree(stage2_run, run)
    # (the tiny test split has no crop of one object alone: held out on train)
    argv = stage2_argv(tiny_dataset, run, "--steps", "2", "--obj-ids", "1", "--part", "one",
                       "--val-split", "train")  # fmt: skip
    assert main(argv) == 0
    assert (run / "stage2-one" / "checkpoint.pt").is_file() and not list(run.glob("*.tmp"))
    est = Estimator.from_checkpoint(run, device="cpu")
    assert isinstance(est.stage2, CropStages)
    main_part, one = est.stage2.parts
    assert (main_part.name, one.name, one.obj_ids) == ("main", "one", [1])
    assert one.served == {1} and main_part.served == set(est.obj_ids) - {1}
    state = torch.load(stage2_run / "stage2" / "checkpoint.pt", weights_only=True)
    for a, b in zip(state["net"].values(), main_part.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)  # the main network as it was
    # the main network trained again keeps the part
    assert main(stage2_argv(tiny_dataset, run, "--steps", "4", "--resume")) == 0
    assert [p.name for p in Estimator.from_checkpoint(run, device="cpu").stage2.parts] == [
        "main", "one"]  # fmt: skip


def _no_train_split(tmp_path, ds):
    shutil.copytree(ds / "models", tmp_path / "models_only" / "models")
    return tmp_path / "models_only"


@pytest.mark.parametrize(
    "make_data,extra,needle",
    [
        (_no_models, [], "no models/models_info.json"),
        (_no_train_split, [], "no 'train*' split folder"),
        (None, ["--resume"], "--resume: no stage-2 state"),
        (None, ["--val-split", "nope"], "--val-split nope: no folder"),
        (None, ["--points", "100"], "--points 100: must be at most --store 64"),
        (None, ["--model", "paper"], "--model: an option of stage 1"),
        (None, ["--rgb-dropout", "1.5"], "--rgb-dropout 1.5: a probability in [0, 1]"),
        (None, ["--part", "main"], "--part 'main': a name of lower-case letters"),
        (None, ["--part", "../up"], "--part '../up': a name of lower-case letters"),
    ],
)
def test_bad_input_is_one_line(tiny_dataset, tmp_path, capsys, make_data, extra, needle):
    data = tiny_dataset if make_data is None else make_data(tmp_path, tiny_dataset)
    out = tmp_path / "run"
    assert main(stage2_argv(data, out, "--steps", "1", *extra)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err, err
    assert not out.exists()  # nothing written


@pytest.mark.parametrize(
    "extra,needle",
    [
        ([], "exists: a stage-2 training is there (use --resume"),
        (["--resume", "--candidate", "vn"], "trains a 'canon' network, not --candidate vn"),
        (["--resume", "--n-keypoints", "6"], "votes for 8 keypoints, not --n-keypoints 6"),
        (["--resume", "--obj-ids", "1,2,3,4,5,6,7"], "object 7 is in no dataset"),
        (["--resume", "--obj-ids", "1,2"], "its stage 1 segments objects [3, 4, 5, 6]"),
    ],
)
def test_a_state_that_does_not_fit_is_one_line(stage2_run, tiny_dataset, capsys, extra, needle):
    mtime = (stage2_run / "stage2" / "checkpoint.pt").stat().st_mtime_ns
    assert main(stage2_argv(tiny_dataset, stage2_run, "--steps", "9", *extra)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert (stage2_run / "stage2" / "checkpoint.pt").stat().st_mtime_ns == mtime


def test_state_for_other_objects_is_refused(stage2_run, tiny_dataset, tmp_path, capsys):
    """A stage 2 alone (no stage 1 in --out) trained on objects 1, 2 does not resume on all."""
    state = torch.load(stage2_run / "stage2" / "checkpoint.pt", weights_only=True)
    (tmp_path / "alone" / "stage2").mkdir(parents=True)
    torch.save({**state, "obj_ids": [1, 2]}, tmp_path / "alone" / "stage2" / "checkpoint.pt")
    assert main(stage2_argv(tiny_dataset, tmp_path / "alone", "--steps", "9", "--resume")) == 2
    err = capsys.readouterr().err.strip()
    assert "was trained for objects [1, 2], --data / --obj-ids give [1, 2, 3, 4, 5, 6]" in err


def test_stage2_options_need_stage_2(tiny_dataset, tmp_path, capsys):
    assert main(["train", "--data", str(tiny_dataset), "--out", str(tmp_path / "r"),
                 "--candidate", "vn", "--store", "64"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.endswith("--candidate, --store: an option of --stage 2 only")
    assert not (tmp_path / "r").exists()


def test_drop_colours_greys_whole_crops_at_the_rate():
    from so3pose.engine.train_crops import GREY, drop_colours

    rgb = torch.rand(4000, 5, 3)
    out = drop_colours(rgb, 0.3, torch.Generator().manual_seed(0))
    dropped = (out == GREY).all(-1).all(-1)  # (B,): whole crops, never single points
    assert torch.equal(out[~dropped], rgb[~dropped])
    assert ((out == GREY).all(-1).any(-1) == dropped).all()
    assert abs(dropped.float().mean().item() - 0.3) < 0.03  # 4000 draws: 4.2 sigma
    assert torch.equal(drop_colours(rgb, 0.0, torch.Generator()), rgb)
    assert (drop_colours(rgb, 1.0, torch.Generator()) == GREY).all()


def test_rgb_dropout_zero_changes_no_draw(tiny_dataset, tmp_path):
    """``--rgb-dropout 0`` trains the very weights of the default; 1 trains others."""
    nets = {}
    for p in ("0", "1"):
        run = tmp_path / p
        assert main(stage2_argv(tiny_dataset, run, "--steps", "2", "--rgb-dropout", p)) == 0
        nets[p] = torch.load(run / "stage2" / "checkpoint.pt", weights_only=True)
    default = tmp_path / "default"
    assert main(stage2_argv(tiny_dataset, default, "--steps", "2")) == 0
    base = torch.load(default / "stage2" / "checkpoint.pt", weights_only=True)["net"]
    assert all(torch.equal(base[k], nets["0"]["net"][k]) for k in base)
    assert any(not torch.equal(base[k], nets["1"]["net"][k]) for k in base)
    assert "drop_gen" in nets["1"]
