"""``so3pose evaluate``: run a trained model over a BOP split, write results and scores."""

import argparse

from so3pose.commands._dataclass_args import add_config_arguments, config_from_args
from so3pose.commands._extras import require_onnx
from so3pose.config import EvalConfig

HELP = "run a checkpoint over a BOP split -> BOP results CSV, scores, plot, overlays"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One option per :class:`EvalConfig` field."""
    add_config_arguments(parser, EvalConfig)


def run(args: argparse.Namespace) -> int:
    from so3pose.engine.evaluate import evaluate

    cfg = config_from_args(EvalConfig, args)
    if cfg.backend == "onnx":
        require_onnx("--backend onnx")
    evaluate(cfg)
    return 0
