"""``so3pose predict``: 6D poses for one RGB-D frame, from a run folder alone."""

import argparse

from so3pose.commands._dataclass_args import add_config_arguments, config_from_args
from so3pose.commands._extras import require_onnx
from so3pose.config import PredictConfig

HELP = "poses for one RGB-D frame (RGB + depth + K) -> JSON [+ overlay PNG]"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One option per :class:`PredictConfig` field."""
    add_config_arguments(parser, PredictConfig)


def run(args: argparse.Namespace) -> int:
    from so3pose.engine.predict import predict

    cfg = config_from_args(PredictConfig, args)
    if cfg.backend == "onnx":
        require_onnx("--backend onnx")
    poses = predict(cfg)
    print(f"{len(poses)} pose(s) written to {cfg.out}")
    for obj_id, _R, t, score in poses:
        print(f"  obj {obj_id:3d}  t = [{t[0]:+.3f} {t[1]:+.3f} {t[2]:+.3f}] m  score {score:.3f}")
    return 0
