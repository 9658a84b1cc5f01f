"""Arguments shared by several commands (not a command itself)."""

import argparse


def add_runtime_arguments(parser: argparse.ArgumentParser) -> None:
    """``--device``, ``--backend``, ``--onnx`` and ``--points``: where and how the network runs."""
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument(
        "--backend",
        default="torch",
        choices=("torch", "onnx"),
        help="network runtime: torch (default) or onnx (ONNX Runtime, CPU)",
    )
    parser.add_argument(
        "--onnx",
        default=None,
        metavar="FILE",
        help="with --backend onnx: a file from `so3pose export` (default: export on the fly; "
        "the first frame's time then includes the export)",
    )
    parser.add_argument(
        "--points",
        type=int,
        default=None,
        metavar="N",
        help="points sampled per frame (default: as in training); more run the network in "
        "passes over disjoint samples of the training count (small objects get more points), "
        "at proportional network time",
    )
    parser.add_argument(
        "--drop-plane",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="sample the points off the frame's dominant plane, the table (default: as in "
        "training)",
    )
