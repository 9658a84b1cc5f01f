"""The ``train`` / ``evaluate`` / ``predict`` options are the config dataclasses' fields.

Each table below sets every field of one config to a value other than its default through the
command line (with the flag names users already type); the test runs ``so3pose <command>`` with
the engine function replaced by a stub and compares the config it received. A field without an
option, or a table that misses a field, fails.
"""

import dataclasses
import subprocess
import sys

import pytest

from so3pose.cli import build_parser, main
from so3pose.config import CropTrainConfig, EvalConfig, PredictConfig, TrainConfig

# field -> (argv fragment, expected value); epochs / minutes / steps are mutually exclusive,
# so the budget is checked in three runs.
TRAIN = {
    "data": (["--data", "d1", "--data", "d2"], ["d1", "d2"]),
    "out": (["--out", "r"], "r"),
    "model": (["--model", "paper"], "paper"),
    "model_overrides": (
        ["--model-arg", "head_hidden=16", "--model-arg", "rgb_arch=resnet18"],
        {"head_hidden": 16, "rgb_arch": "resnet18"},
    ),
    "obj_ids": (["--obj-ids", "1,5"], [1, 5]),
    "train_splits": (["--split", "train_a", "--split", "train_b"], ["train_a", "train_b"]),
    "val_split": (["--val-split", "test"], "test"),
    "steps": (["--steps", "7"], 7),
    "batch_size": (["--batch-size", "3"], 3),
    "n_points": (["--points", "2048"], 2048),
    "n_keypoints": (["--n-keypoints", "6"], 6),
    "image_scale": (["--image-scale", "0.5"], 0.5),
    "depth_fill": (["--depth-fill"], True),
    "drop_plane": (["--no-drop-plane"], False),
    "lr_schedule": (["--lr-schedule", "cosine"], "cosine"),
    "lr_min": (["--lr-min", "2e-5"], 2e-5),
    "lr_max": (["--lr-max", "2e-3"], 2e-3),
    "n_cycles": (["--n-cycles", "5"], 5),
    "weight_decay": (["--weight-decay", "1e-4"], 1e-4),
    "device": (["--device", "cpu"], "cpu"),
    "workers": (["--workers", "1"], 1),
    "seed": (["--seed", "3"], 3),
    "init": (["--init", "runs/x"], "runs/x"),
    "augment": (["--no-augment"], False),
    "rgb_dropout": (["--rgb-dropout", "0.3"], 0.3),
    "amp": (["--no-amp"], False),
    "ckpt_every": (["--ckpt-every", "50"], 50),
    "val_every": (["--val-every", "25"], 25),
    "max_val_frames": (["--max-val-frames", "40"], 40),
}
BUDGET = {"epochs": (["--epochs", "3"], 3), "minutes": (["--minutes", "2.5"], 2.5)}

RUNTIME = {
    "icp": (["--icp"], True),
    "search": (["--search"], True),
    "device": (["--device", "cpu"], "cpu"),
    "backend": (["--backend", "onnx"], "onnx"),
    "onnx": (["--onnx", "m.onnx"], "m.onnx"),
    "points": (["--points", "700"], 700),
    "drop_plane": (["--no-drop-plane"], False),
    "stage2": (["--no-stage2"], False),
    "stage2_draws": (["--stage2-draws", "4"], 4),
    "compile": (["--compile"], True),
    "max_depth": (["--max-depth", "1.5"], 1.5),
}
EVALUATE = RUNTIME | {
    "run": (["--run", "r"], "r"),
    "dataset": (["--dataset", "ds"], "ds"),
    "out": (["--out", "o"], "o"),
    "split": (["--split", "val"], "val"),
    "targets": (["--targets", "t.json"], "t.json"),
    "oracle": (["--oracle"], True),
    "workers": (["--workers", "1"], 1),
    "jobs": (["--jobs", "2"], 2),
    "n_overlays": (["--overlays", "2"], 2),
    "symmetric_ids": (["--symmetric-ids", "1,2"], [1, 2]),
    "max_frames": (["--max-frames", "5"], 5),
    "grey": (["--grey"], True),
}
PREDICT = RUNTIME | {
    "run": (["--run", "r"], "r"),
    "rgb": (["--rgb", "c.png"], "c.png"),
    "depth": (["--depth", "d.png"], "d.png"),
    "K": (["--K", "500,510.5,320,240"], (500.0, 510.5, 320.0, 240.0)),
    "out": (["--out", "p.json"], "p.json"),
    "depth_scale": (["--depth-scale", "0.1"], 0.1),
    "overlay": (["--overlay", "o.png"], "o.png"),
}
# so3pose train --stage 2: its own config; the options shared with stage 1 have the same flags
TRAIN2 = {
    "data": (["--data", "d1", "--data", "d2"], ["d1", "d2"]),
    "out": (["--out", "r"], "r"),
    "candidate": (["--candidate", "vn"], "vn"),
    "obj_ids": (["--obj-ids", "1,5"], [1, 5]),
    "part": (["--part", "mug"], "mug"),
    "train_splits": (["--split", "train_a"], ["train_a"]),
    "val_split": (["--val-split", "val"], "val"),
    "steps": (["--steps", "7"], 7),
    "batch_size": (["--batch-size", "3"], 3),
    "n_points": (["--points", "64"], 64),
    "store": (["--store", "200"], 200),
    "crops_per_instance": (["--crops-per-instance", "3"], 3),
    "seg_noise": (["--seg-noise", "0"], 0),
    "n_keypoints": (["--n-keypoints", "6"], 6),
    "lr": (["--lr", "2e-3"], 2e-3),
    "eval_every": (["--eval-every", "2.5"], 2.5),
    "eval_stride": (["--eval-stride", "1"], 1),
    "rgb_dropout": (["--rgb-dropout", "0.3"], 0.3),
    "threads": (["--threads", "2"], 2),
    "seed": (["--seed", "3"], 3),
}
BUDGET2 = {"minutes": (["--minutes", "2.5"], 2.5)}
CASES = {
    "train": (TrainConfig, TRAIN | BUDGET, "so3pose.engine.train.train"),
    "evaluate": (EvalConfig, EVALUATE, "so3pose.engine.evaluate.evaluate"),
    "predict": (PredictConfig, PREDICT, "so3pose.engine.predict.predict"),
    "train --stage 2": (
        CropTrainConfig,
        TRAIN2 | BUDGET2,
        "so3pose.engine.train_crops.train_crops",
    ),
}


def _run(monkeypatch, command: str, argv: list[str]):
    """The config ``so3pose <command> argv`` hands to the engine (which is stubbed out)."""
    import importlib

    _cls, _table, target = CASES[command]
    module, name = target.rsplit(".", 1)
    got = []
    monkeypatch.setattr(
        importlib.import_module(module), name, lambda cfg, **kw: got.append(cfg) or []
    )
    assert main([*command.split(), *argv]) == 0
    return got[0]


@pytest.mark.parametrize("command", list(CASES))
def test_every_field_is_reachable_from_the_command_line(monkeypatch, command):
    cls, table, _ = CASES[command]
    assert set(table) == {f.name for f in dataclasses.fields(cls)}, "a field without a row"
    runs = [[k for k in table if k not in BUDGET]]
    if command.startswith("train"):
        runs += [["data", "out", b] for b in (BUDGET if command == "train" else BUDGET2)]
    for keys in runs:
        argv = [a for k in keys for a in table[k][0]]
        cfg = _run(monkeypatch, command, argv)
        for k in keys:
            assert getattr(cfg, k) == table[k][1], (command, k)


def test_defaults_are_the_dataclass_defaults(monkeypatch):
    cfg = _run(monkeypatch, "train", ["--data", "d", "--out", "r"])
    assert cfg == TrainConfig(data=["d"], out="r")
    cfg = _run(monkeypatch, "evaluate", ["--run", "r", "--dataset", "ds", "--out", "o"])
    assert cfg == EvalConfig(run="r", dataset="ds", out="o")
    cfg = _run(monkeypatch, "train --stage 2", ["--data", "d", "--out", "r"])
    assert cfg == CropTrainConfig(data=["d"], out="r") and cfg.minutes == 25.0


@pytest.mark.parametrize("command", list(CASES))
def test_help_lists_every_field(command):
    cls, table, _ = CASES[command]
    choices = build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    text = choices[command.split()[0]].format_help()
    for name, (argv, _value) in table.items():
        assert argv[0] in text, (command, name)
    for f in dataclasses.fields(cls):  # each field's help is its docstring
        assert f.name in table


def test_choices_come_from_the_models_and_the_runtimes():
    from so3pose.models import MODEL_NAMES
    from so3pose.runtime_onnx import BACKENDS

    sub = build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    by_flag = {a.option_strings[0]: a for a in sub["train"]._actions if a.option_strings}
    assert tuple(by_flag["--model"].choices) == tuple(MODEL_NAMES)
    by_flag = {a.option_strings[0]: a for a in sub["predict"]._actions if a.option_strings}
    assert tuple(by_flag["--backend"].choices) == tuple(BACKENDS)
    assert "--model" in sub["train"].format_help() and "E+F+S" in sub["train"].format_help()


def test_building_the_parser_imports_no_torch():
    code = "import sys, so3pose.cli as c; c.build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize(
    "command,argv,needle",
    [
        ("train", ["--data", "d", "--out", "r", "--obj-ids", "1,x"], "--obj-ids"),
        ("train", ["--data", "d", "--out", "r", "--model-arg", "novalue"], "--model-arg"),
        ("train", ["--data", "d", "--out", "r", "--n-cycles", "0"], "--n-cycles"),
        ("train", ["--data", "d", "--out", "r", "--max-val-frames", "0"], "--max-val-frames"),
        ("train", ["--data", "d", "--out", "r", "--weight-decay", "-1"], "--weight-decay"),
        ("evaluate", ["--run", "r", "--dataset", "d", "--out", "o", "--symmetric-ids", ","],
         "--symmetric-ids"),
        ("predict", ["--run", "r", "--rgb", "c", "--depth", "d", "--K", "1,2,3", "--out", "p"],
         "--K"),
        ("train --stage 2", ["--data", "d", "--out", "r", "--eval-stride", "0"], "--eval-stride"),
        ("train --stage 2", ["--data", "d", "--out", "r", "--obj-ids", "1,x"], "--obj-ids"),
        ("train --stage 2", ["--data", "d", "--out", "r", "--epochs", "2"], "--epochs"),
        ("train", ["--data", "d", "--out", "r", "--seg-noise", "1"], "--seg-noise"),
    ],
)  # fmt: skip
def test_malformed_values_are_one_line(monkeypatch, capsys, command, argv, needle):
    _cls, _table, target = CASES[command]
    import importlib

    module, name = target.rsplit(".", 1)
    monkeypatch.setattr(importlib.import_module(module), name, lambda *a, **k: pytest.fail())
    assert main([*command.split(), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err
