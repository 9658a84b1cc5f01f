"""``so3pose train``: train a pose network on one or more BOP datasets.

Examples::

    so3pose train --data ds --out runs/demo --steps 2000 --batch-size 4
    so3pose train --data ds --out runs/demo --resume           # continue after an interruption
    torchrun --nproc_per_node 2 -m so3pose.cli train --data ds --out runs/ddp --epochs 10
    # (DDP: NCCL on GPUs, gloo on CPU; --batch-size is per rank; rank 0 writes the run folder)

The run folder layout is described in :mod:`so3pose.engine`.
"""

import argparse

from so3pose.commands._dataclass_args import add_config_arguments, config_from_args
from so3pose.config import TrainConfig

HELP = "train on BOP datasets (writes a run folder; --resume continues it)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One option per :class:`TrainConfig` field, and ``--resume``."""
    add_config_arguments(parser, TrainConfig)
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )


def run(args: argparse.Namespace) -> int:
    from so3pose.engine.train import train

    train(config_from_args(TrainConfig, args), resume=args.resume)
    return 0
