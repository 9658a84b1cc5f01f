"""``so3pose bench``: the benchmark table of ``benchmarks/run.py`` (latency, training, ratios)."""

import argparse
import importlib.util
from pathlib import Path

from so3pose.errors import So3poseError

HELP = "per-frame latency by stage, training throughput and memory, other benchmarks' ratios"

SCRIPT = Path(__file__).resolve().parents[3] / "benchmarks" / "run.py"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="CI-size run (small inputs)")
    parser.add_argument("--models", nargs="+", default=["small", "paper"], metavar="NAME")
    parser.add_argument("--repeats", type=int, default=None, help="runs per figure (default 5)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument(
        "--backends",
        nargs="+",
        default=None,
        choices=("torch", "onnx"),
        help="network runtimes of the latency table (default: torch, and onnx when onnx and "
        "onnxruntime are installed)",
    )
    parser.add_argument(
        "--skip", nargs="*", default=[], choices=("latency", "train", "ratios"), help="sections"
    )
    parser.add_argument(
        "--device",
        default="cpu",
        choices=("cpu", "cuda"),
        help="where the network runs (default cpu; cuda leaves the ONNX rows out)",
    )
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the raw figures")
    parser.add_argument(
        "--omp-wait-policy",
        default="auto",
        choices=("auto", "passive", "active", "inherit"),
        help="OMP_WAIT_POLICY of the measuring processes (default auto: active on an idle "
        "machine, passive on a busy one)",
    )


def run(args: argparse.Namespace) -> int:
    if not SCRIPT.is_file():
        raise So3poseError(
            f"so3pose bench runs {SCRIPT}, which is missing: run it from a source checkout"
        )
    argv = ["--models", *args.models, "--threads", str(args.threads)]
    argv += ["--backends", *args.backends] if args.backends else []
    argv += ["--quick"] if args.quick else []
    argv += ["--repeats", str(args.repeats)] if args.repeats else []
    argv += ["--skip", *args.skip] if args.skip else []
    argv += ["--json", args.json] if args.json else []
    argv += ["--omp-wait-policy", args.omp_wait_policy, "--device", args.device]
    spec = importlib.util.spec_from_file_location("so3pose_benchmarks_run", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return int(module.main(argv))
