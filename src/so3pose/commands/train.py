"""``so3pose train``: train a pose network on one or more BOP datasets.

Examples::

    so3pose train --data ds --out runs/demo --steps 2000 --batch-size 4
    so3pose train --data ds --out runs/demo --resume           # continue after an interruption
    torchrun --nproc_per_node 2 -m so3pose.cli train --data ds --out runs/ddp --epochs 10
    # (DDP: NCCL on GPUs, gloo on CPU; --batch-size is per rank; rank 0 writes the run folder)
    so3pose train --stage 2 --data ds --out runs/demo --minutes 25  # the crop network
    so3pose train --stage 2 --data ds --out runs/demo --minutes 40 --resume

``--stage 1`` (the default) trains the scene network (:class:`so3pose.config.TrainConfig`,
:mod:`so3pose.engine.train`); ``--stage 2`` the object-centred crop network of
:mod:`so3pose.stage2` (:class:`so3pose.config.CropTrainConfig`,
:mod:`so3pose.engine.train_crops`) into ``RUN/stage2/`` and ``RUN/stage2.pt``. The options both
configs have (``--data``, ``--out``, ``--minutes``, ``--points``, ...) are one option each, with
each stage's meaning in its help; an option of the other stage is a one-line error.

The run folder layout is described in :mod:`so3pose.engine`.
"""

import argparse
import dataclasses

from so3pose.commands._dataclass_args import (
    add_config_arguments,
    config_from_args,
    field_help,
    given_flags,
)
from so3pose.config import CropTrainConfig, TrainConfig
from so3pose.errors import So3poseError

HELP = "train on BOP datasets (writes a run folder; --resume continues it; --stage 2: crop net)"

SHARED = tuple(
    f.name
    for f in dataclasses.fields(CropTrainConfig)
    if f.name in {g.name for g in dataclasses.fields(TrainConfig)}
)
"""Fields of both configs: one option, read by the stage that runs."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--stage``, one option per :class:`TrainConfig` field, ``--resume``, and the
    :class:`CropTrainConfig` fields of stage 2 alone in their own group."""
    parser.add_argument(
        "--stage",
        type=int,
        choices=(1, 2),
        default=1,
        help="1: the scene network (stage 1, the default); 2: the object-centred crop network "
        "(stage 2), trained into RUN/stage2/ and written to RUN/stage2.pt, which evaluate, "
        "predict and export attach from then on",
    )
    notes = {n: "With --stage 2: " + field_help(CropTrainConfig, n) for n in SHARED}
    add_config_arguments(parser, TrainConfig, extra_notes=notes)
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    group = parser.add_argument_group("stage 2 (with --stage 2)")
    add_config_arguments(group, CropTrainConfig, skip=SHARED)


def _refuse(flags: list[str], why: str) -> None:
    if flags:
        raise So3poseError(f"{', '.join(flags)}: {why}")


def run(args: argparse.Namespace) -> int:
    stage1_only = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in SHARED]
    stage2_only = [f.name for f in dataclasses.fields(CropTrainConfig) if f.name not in SHARED]
    if args.stage == 2:
        _refuse(given_flags(TrainConfig, args, stage1_only), "an option of stage 1, not --stage 2")
        from so3pose.engine.train_crops import train_crops

        train_crops(config_from_args(CropTrainConfig, args), resume=args.resume)
        return 0
    _refuse(given_flags(CropTrainConfig, args, stage2_only), "an option of --stage 2 only")
    from so3pose.engine.train import train

    train(config_from_args(TrainConfig, args), resume=args.resume)
    return 0
