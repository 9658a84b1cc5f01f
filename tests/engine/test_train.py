"""Training: run folder layout, checkpoints, resume errors, learning rate in the log."""

import json

import numpy as np
import pytest
import torch
from engine_tiny import train_argv

from so3pose.cli import main
from so3pose.engine import RunPaths
from so3pose.engine.logging_utils import read_jsonl
from so3pose.engine.schedule import LRSchedule


def test_run_folder_layout(trained_run):
    paths = RunPaths(trained_run)
    cfg = json.loads(paths.config.read_text())
    assert cfg["train"]["steps"] == 2 and cfg["obj_ids"] == [1, 2, 3, 4, 5, 6]
    assert cfg["train"]["n_points"] == 512
    ckpt = torch.load(paths.last, weights_only=True)
    assert cfg["model_config"] == json.loads(json.dumps(ckpt["model_config"]))
    assert cfg["model_config"]["head_hidden"] == 16 and cfg["model_name"] == "small"
    kp = json.loads(paths.keypoints.read_text())
    assert set(kp["objects"]) == {str(i) for i in range(1, 7)}
    info = json.loads(paths.models_info.read_text())
    assert set(info) == {str(i) for i in range(1, 7)}
    with np.load(paths.model_points) as pts:
        assert pts["obj_000001"].shape[1] == 3
    for ckpt_path in (paths.last, paths.best):
        ckpt = torch.load(ckpt_path, weights_only=True)
        assert ckpt["step"] == 2 and ckpt["obj_ids"] == [1, 2, 3, 4, 5, 6]
        assert ckpt["keypoints"]["1"].shape == (9, 3)
    recs = read_jsonl(paths.log)
    train = [r for r in recs if r["kind"] == "train"]
    assert [r["step"] for r in train] == [1, 2]
    assert all(np.isfinite(r["loss_total"]) for r in train)
    assert any(r["kind"] == "val" for r in recs)
    sched = LRSchedule("cyclic", 1e-5, 1e-3, 3)
    assert [r["lr"] for r in train] == pytest.approx([sched.lr(0 / 2), sched.lr(1 / 2)])


def test_existing_run_needs_resume(trained_run, tiny_dataset, capsys):
    assert main(train_argv(tiny_dataset, trained_run, "--steps", "3")) == 2
    assert "--resume" in capsys.readouterr().err


def test_resume_with_another_model_config_is_one_line_error(trained_run, tiny_dataset, capsys):
    argv = train_argv(tiny_dataset, trained_run, "--steps", "3", "--resume")
    argv[argv.index("head_hidden=16")] = "head_hidden=24"
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "another model config" in err and "head_hidden" in err
    cfg = json.loads(RunPaths(trained_run).config.read_text())
    assert cfg["model_config"]["head_hidden"] == 16 and cfg["train"]["steps"] == 2


@pytest.mark.parametrize("option", ["k=0", "vn_dilations=[1,2]", 'vn_global="object"'])
def test_bad_model_option_is_one_line_and_writes_nothing(tiny_dataset, tmp_path, capsys, option):
    out = tmp_path / "run"
    assert main(train_argv(tiny_dataset, out, "--steps", "1", "--model-arg", option)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option.split("=")[0] in err
    assert not out.exists() or not any(out.iterdir())


def test_resume_without_checkpoint(tiny_dataset, tmp_path, capsys):
    assert main(train_argv(tiny_dataset, tmp_path / "new", "--steps", "1", "--resume")) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_corrupt_last_checkpoint_on_resume_is_one_line(trained_run, tiny_dataset, tmp_path, capsys):
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(trained_run, run)
    last = RunPaths(run).last
    last.write_bytes(last.read_bytes()[:1000])  # e.g. a disk that filled up under another tool
    assert main(train_argv(tiny_dataset, run, "--steps", "3", "--resume")) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot read checkpoint" in err and "last.pt" in err


def test_minutes_budget_stops_and_saves(tiny_dataset, tmp_path):
    run = tmp_path / "r"
    assert main(train_argv(tiny_dataset, run, "--minutes", "0.0001")) == 0
    ckpt = torch.load(RunPaths(run).last, weights_only=True)
    assert ckpt["step"] == 1 and ckpt["elapsed_s"] > 0.006


def test_ctrl_c_saves_last_checkpoint(tiny_dataset, tmp_path, monkeypatch):
    from so3pose.engine import train as train_mod

    original = train_mod.Trainer.train_step

    def interrupting(self, batch):
        if self.step == 2:
            raise KeyboardInterrupt
        return original(self, batch)

    monkeypatch.setattr(train_mod.Trainer, "train_step", interrupting)
    run = tmp_path / "r"
    assert main(train_argv(tiny_dataset, run, "--steps", "5", "--ckpt-every", "100")) == 130
    assert torch.load(RunPaths(run).last, weights_only=True)["step"] == 2


def test_all_frames_unusable_is_one_line_error(tiny_dataset, tmp_path, capsys):
    import shutil

    import cv2

    data = tmp_path / "ds"
    shutil.copytree(tiny_dataset, data)
    for png in (data / "train").glob("*/depth/*.png"):
        cv2.imwrite(str(png), np.zeros((64, 80), np.uint16))  # all-zero depth everywhere
    assert main(train_argv(data, tmp_path / "r", "--epochs", "1")) == 2
    err = capsys.readouterr().err.strip().splitlines()  # the progress bar, then the error
    assert err[-1].startswith("so3pose train: error:") and "no usable training frame" in err[-1]


def test_init_starts_from_the_weights_of_another_run(trained_run, tiny_dataset, tmp_path):
    out = tmp_path / "finetune"
    argv = train_argv(tiny_dataset, out, "--steps", "1", "--init", str(trained_run),
                      "--lr-min", "1e-30", "--lr-max", "1e-30")  # fmt: skip
    assert main(argv) == 0
    src = torch.load(RunPaths(trained_run).last, weights_only=True)["model"]
    got = torch.load(RunPaths(out).last, weights_only=True)
    assert got["step"] == 1  # a new run: its own step count
    weights = [k for k in src if "running_" not in k and "num_batches" not in k]  # no BN stats
    assert len(weights) > 20
    for k in weights:  # a 1e-30 learning rate: the loaded weights, unchanged
        torch.testing.assert_close(got["model"][k], src[k], rtol=0, atol=1e-20)
    assert any(r["kind"] == "init" for r in read_jsonl(RunPaths(out).log))


def test_init_with_other_objects_is_one_line_error(trained_run, tiny_dataset, tmp_path, capsys):
    out = tmp_path / "other"
    argv = train_argv(tiny_dataset, out, "--steps", "1", "--init",
                      str(trained_run), "--obj-ids", "1,2")  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--init" in err
    assert not out.exists() or not any(out.iterdir())  # checked before the run folder is written


def test_init_takes_over_the_checkpoints_keypoints(trained_run, tiny_dataset, tmp_path):
    ckpt = torch.load(RunPaths(trained_run).last, weights_only=True)
    for k in ckpt["keypoints"]:  # as if computed from an earlier version of the mesh
        ckpt["keypoints"][k] = ckpt["keypoints"][k] + 0.01
    src = tmp_path / "shifted.pt"
    torch.save(ckpt, src)
    out = tmp_path / "finetune"
    assert main(train_argv(tiny_dataset, out, "--steps", "1", "--init", str(src))) == 0
    got = torch.load(RunPaths(out).last, weights_only=True)
    cache = json.loads(RunPaths(out).keypoints.read_text())["objects"]
    for k, want in ckpt["keypoints"].items():
        torch.testing.assert_close(got["keypoints"][k], want)
        entry = cache[k][str(want.shape[0] - 1)]
        np.testing.assert_allclose(entry["kp"] + [entry["ctr"]], want.numpy())
