"""Training config and ``so3pose train`` argument validation."""

import pytest

from so3pose.cli import main
from so3pose.config import TrainConfig
from so3pose.errors import So3poseError


def test_defaults_and_roundtrip():
    cfg = TrainConfig(data=["d"], out="r")
    assert cfg.epochs == 10 and cfg.resolved_n_points == 1024
    assert TrainConfig(data=["d"], out="r", model="paper").resolved_n_points == 12800
    again = TrainConfig.from_dict(cfg.to_dict() | {"unknown_future_key": 1})
    assert again == cfg


@pytest.mark.parametrize(
    "kwargs,pattern",
    [
        ({"data": []}, "--data"),
        ({"model": "huge"}, "--model"),
        ({"epochs": 1, "steps": 2}, "only one"),
        ({"steps": 0}, "--steps"),
        ({"minutes": -1.0}, "--minutes"),
        ({"batch_size": 0}, "--batch-size"),
        ({"lr_min": 1e-2, "lr_max": 1e-3}, "lr_min"),
        ({"obj_ids": [0]}, "--obj-ids"),
    ],
)
def test_invalid_config(kwargs, pattern):
    with pytest.raises(So3poseError, match=pattern):
        TrainConfig(**({"data": ["d"], "out": "r"} | kwargs))


def test_cli_train_errors_are_one_line(tmp_path, capsys):
    assert (
        main(
            [
                "train",
                "--data",
                str(tmp_path / "nope"),
                "--out",
                str(tmp_path / "r"),
                "--steps",
                "2",
                "--device",
                "cpu",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nope" in err
    assert (
        main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--obj-ids", "1,x"])
        == 2
    )
    assert "--obj-ids" in capsys.readouterr().err
