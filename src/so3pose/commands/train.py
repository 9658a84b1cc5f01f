"""``so3pose train``: train a pose network on one or more BOP datasets.

Examples::

    so3pose train --data ds --out runs/demo --steps 2000 --batch-size 4
    so3pose train --data ds --out runs/demo --resume           # continue after an interruption
    torchrun --nproc_per_node 2 -m so3pose.cli train --data ds --out runs/ddp --epochs 10
    # (DDP: NCCL on GPUs, gloo on CPU; --batch-size is per rank; rank 0 writes the run folder)

The run folder layout is described in :mod:`so3pose.engine`.
"""

import argparse
import json

from so3pose.config import MODEL_CHOICES, TrainConfig
from so3pose.errors import So3poseError

HELP = "train on BOP datasets (writes a run folder; --resume continues it)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data",
        action="append",
        required=True,
        metavar="DIR",
        help="BOP dataset folder (repeatable)",
    )
    parser.add_argument("--out", required=True, metavar="RUN", help="run folder to write")
    parser.add_argument("--model", default="small", choices=MODEL_CHOICES)
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--epochs", type=int, help="epochs to train (default 10)")
    budget.add_argument("--minutes", type=float, help="wall-clock training budget")
    budget.add_argument("--steps", type=int, help="optimizer steps to train")
    parser.add_argument("--batch-size", type=int, default=4, help="per process (DDP: per rank)")
    parser.add_argument(
        "--points",
        type=int,
        default=None,
        help="points sampled per frame (default 12800 for paper, else 1024)",
    )
    parser.add_argument(
        "--image-scale",
        type=float,
        default=1.0,
        help="resize RGB by this factor for the network (e.g. 0.5)",
    )
    parser.add_argument(
        "--depth-fill",
        action="store_true",
        help="fill depth holes before sampling (as the paper on YCB-V)",
    )
    parser.add_argument(
        "--drop-plane",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="sample the points off each frame's dominant plane, the table (default: on)",
    )
    parser.add_argument("--lr-schedule", default="cyclic", choices=("cyclic", "cosine"))
    parser.add_argument("--lr-min", type=float, default=1e-5)
    parser.add_argument("--lr-max", type=float, default=1e-3)
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--workers", type=int, default=2, help="data-loading processes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    parser.add_argument(
        "--init",
        default=None,
        metavar="RUN_OR_PT",
        help="start from these weights (same model, objects and keypoints; fine-tuning)",
    )
    parser.add_argument(
        "--obj-ids",
        default=None,
        metavar="IDS",
        help="comma-separated object ids to learn (default: all)",
    )
    parser.add_argument(
        "--split",
        action="append",
        default=None,
        dest="splits",
        metavar="NAME",
        help="training split (repeatable; default: every 'train*' split)",
    )
    parser.add_argument(
        "--val-split",
        default=None,
        metavar="NAME",
        help="split of the first dataset for validation losses",
    )
    parser.add_argument("--ckpt-every", type=int, default=200, metavar="STEPS")
    parser.add_argument(
        "--val-every",
        type=int,
        default=None,
        metavar="STEPS",
        help="validate every STEPS steps (default: each epoch end)",
    )
    parser.add_argument("--no-augment", action="store_true", help="no colour/depth augmentation")
    parser.add_argument("--no-amp", action="store_true", help="no mixed precision on CUDA")
    parser.add_argument(
        "--model-arg",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a model config field (VALUE parsed as JSON)",
    )


def parse_int_list(text: str | None, option: str) -> list[int] | None:
    if text is None:
        return None
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise So3poseError(f"{option} {text!r}: expected comma-separated integers") from None
    if not values:
        raise So3poseError(f"{option} {text!r}: expected comma-separated integers")
    return values


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise So3poseError(f"--model-arg {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    return TrainConfig(
        data=list(args.data),
        out=args.out,
        model=args.model,
        model_overrides=parse_overrides(args.model_arg),
        obj_ids=parse_int_list(args.obj_ids, "--obj-ids"),
        train_splits=args.splits,
        val_split=args.val_split,
        epochs=args.epochs,
        minutes=args.minutes,
        steps=args.steps,
        batch_size=args.batch_size,
        n_points=args.points,
        image_scale=args.image_scale,
        depth_fill=args.depth_fill,
        drop_plane=args.drop_plane,
        lr_schedule=args.lr_schedule,
        lr_min=args.lr_min,
        lr_max=args.lr_max,
        device=args.device,
        workers=args.workers,
        seed=args.seed,
        init=args.init,
        augment=not args.no_augment,
        amp=not args.no_amp,
        ckpt_every=args.ckpt_every,
        val_every=args.val_every,
    )


def run(args: argparse.Namespace) -> int:
    from so3pose.engine.train import train

    train(config_from_args(args), resume=args.resume)
    return 0
