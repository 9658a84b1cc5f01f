"""Shared plumbing of the accuracy studies (``benchmarks/study_*.py``).

Everything goes through the project's own pieces: renders by ``so3pose.data.synth`` (via
``so3pose.engine.demo.ensure_split``, cached with completion markers), training by
``so3pose.engine.train`` (via ``train_demo_model``: the ``small`` recipe of ``so3pose demo``,
resumable), evaluation by ``so3pose.engine.evaluate`` (so the numbers are the ones
``so3pose evaluate`` prints). A study run again with the same settings reuses what is done.

``--quick`` shrinks every size (images, budget) to check that a study runs end to end; its
numbers mean nothing.
"""

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch

from so3pose.engine import demo

KEYS = ("adds_auc", "add_s_auc", "add_s_01d")
COLS = ("ADD-S AUC", "ADD(-S) AUC", "ADD(-S)-0.1d")


def common_args(parser: argparse.ArgumentParser, out: str, minutes: float) -> None:
    parser.add_argument("--out", default=out, help="working folder (renders and runs reused)")
    parser.add_argument("--minutes", type=float, default=minutes, help="training budget per model")
    parser.add_argument("--train-images", type=int, default=1500)
    parser.add_argument("--test-images", type=int, default=200)
    parser.add_argument("--icp", action="store_true", help="also evaluate with ICP")
    parser.add_argument(
        "--search", action="store_true", help="also evaluate with the model-based pose search"
    )
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument(
        "--points", type=int, default=None, help="points per test frame (default: as trained)"
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")


def apply_quick(args: argparse.Namespace) -> None:
    """Tiny sizes for ``--quick`` and the thread count."""
    torch.set_num_threads(args.threads)
    if args.quick:
        args.minutes = min(args.minutes, 0.2)
        args.train_images = min(args.train_images, 8)
        args.test_images = min(args.test_images, 4)


def train_and_evaluate(
    data_train: Path,
    run_dir: Path,
    model: str,
    minutes: float,
    tests: dict[str, tuple[Path, str]],
    eval_root: Path,
    icp: bool,
    device: str,
    search: bool = False,
    points: int | None = None,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Train ``model`` on ``data_train``'s train split, evaluate it on each named test split.

    Args:
        tests: name -> (dataset folder, split).
        points: points per test frame (``so3pose evaluate --points``; None: as trained).

    Returns:
        name -> {"no_icp": report[, "icp": report][, "search": report]}.
    """
    t0 = time.perf_counter()
    demo.train_demo_model(data_train, run_dir, minutes, device=device, model=model)
    print(f"[{model}] trained ({minutes:g} min budget) in {time.perf_counter() - t0:.0f} s")
    modes = ("no_icp",) + (("icp",) if icp else ()) + (("search",) if search else ())
    out = {}
    for name, (ds, split) in tests.items():
        out[name] = demo.evaluate_modes(
            run_dir,
            ds,
            eval_root / name,
            device=device,
            n_overlays=2,
            split=split,
            modes=modes,
            points=points,
        )
    return out


def n_params(run_dir: Path) -> int:
    ckpt = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)
    buffers = ("running_var", "running_mean", "num_batches_tracked")
    return int(sum(v.numel() for k, v in ckpt["model"].items() if not k.endswith(buffers)))


def steps_of(run_dir: Path) -> int:
    return int(torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)["step"])


def markdown(header: list[str], rows: list[list[Any]]) -> str:
    """A markdown table (floats with 1 decimal)."""

    def cell(x: Any) -> str:
        return f"{x:.1f}" if isinstance(x, float) else str(x)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return "\n".join(lines)


def save(out: Path, name: str, table: str, doc: dict[str, Any]) -> None:
    """Print the table and write it (and the raw numbers) under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.md").write_text(table + "\n")
    (out / f"{name}.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(table)
    print(f"written: {out / (name + '.md')} and {out / (name + '.json')}")
