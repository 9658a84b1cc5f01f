"""``so3pose evaluate``: run a trained model over a BOP split, write results and scores."""

import argparse

from so3pose.commands._common import add_runtime_arguments
from so3pose.commands.train import parse_int_list
from so3pose.config import EvalConfig

HELP = "run a checkpoint over a BOP split -> BOP results CSV, scores, plot, overlays"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="run folder (or a checkpoint file)")
    parser.add_argument("--dataset", required=True, metavar="DIR", help="BOP dataset folder")
    parser.add_argument("--split", default="test")
    parser.add_argument(
        "--targets",
        default=None,
        metavar="FILE",
        help="BOP targets json (default: <dataset>/<split>_targets_bop19.json, or "
        "test_targets_bop19.json for a test* split, when present)",
    )
    parser.add_argument("--icp", action="store_true", help="refine poses with ICP")
    parser.add_argument(
        "--search",
        action="store_true",
        help="model-based pose search after the network: ICP from 1024 rotations about the "
        "estimated centre, scored on the depth image (so3pose.geometry.pose_search)",
    )
    parser.add_argument(
        "--oracle",
        action="store_true",
        help="vote with ground-truth labels and offsets (checks all but the network)",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_runtime_arguments(parser)
    parser.add_argument("--workers", type=int, default=0, help="data-loading processes")
    parser.add_argument(
        "--overlays", type=int, default=4, metavar="N", help="overlay images of the first N frames"
    )
    parser.add_argument(
        "--symmetric-ids",
        default=None,
        metavar="IDS",
        help="comma-separated ids scored with ADD-S (default: from models_info)",
    )
    parser.add_argument(
        "--max-frames", type=int, default=None, metavar="N", help="evaluate only the first N frames"
    )


def run(args: argparse.Namespace) -> int:
    from so3pose.engine.evaluate import evaluate

    cfg = EvalConfig(
        run=args.run,
        dataset=args.dataset,
        out=args.out,
        split=args.split,
        targets=args.targets,
        icp=args.icp,
        search=args.search,
        oracle=args.oracle,
        device=args.device,
        backend=args.backend,
        onnx=args.onnx,
        workers=args.workers,
        n_overlays=args.overlays,
        symmetric_ids=parse_int_list(args.symmetric_ids, "--symmetric-ids"),
        max_frames=args.max_frames,
        points=args.points,
        drop_plane=args.drop_plane,
    )
    evaluate(cfg)
    return 0
