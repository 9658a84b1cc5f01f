"""``so3pose score``: score a BOP results CSV against a BOP split (no model needed)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from so3pose import scoring
from so3pose.data import bop
from so3pose.errors import So3poseError

HELP = "Score a BOP results CSV against a BOP split: ADD(-S) AUC / 0.1d and BOP19 MSSD / MSPD."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's arguments."""
    parser.add_argument("--dataset", required=True, help="BOP dataset folder (models*/, split/)")
    parser.add_argument("--split", default="test", help="split folder name (default: test)")
    parser.add_argument("--results", required=True, help="BOP results CSV (t in mm)")
    parser.add_argument(
        "--targets",
        default=None,
        help="targets JSON (default: <dataset>/<split>_targets_bop19.json, or "
        "test_targets_bop19.json for a test* split, when present, else every ground-truth "
        "instance)",
    )
    parser.add_argument(
        "--symmetric-ids",
        default=None,
        help="comma-separated object ids scored with ADD-S in ADD(-S) (default: objects with "
        "symmetries in models_info.json; the YCB-V tables use 13,16,19,20,21)",
    )
    parser.add_argument("--out", default=None, help="write the JSON report here (atomically)")


def parse_ids(text: str | None) -> list[int] | None:
    """``"13,16"`` -> [13, 16]; None stays None; an empty string is an empty list."""
    if text is None:
        return None
    items = [s.strip() for s in text.split(",") if s.strip()]
    try:
        return [int(s) for s in items]
    except ValueError:
        raise So3poseError(
            f"--symmetric-ids: expected comma-separated integers, got {text!r}"
        ) from None


def run(args: argparse.Namespace) -> int:
    """Read the results, score them, print the table and write the report."""
    sym_ids = parse_ids(args.symmetric_ids)
    dataset = Path(args.dataset)
    if not dataset.is_dir():
        raise So3poseError(f"--dataset {dataset}: folder not found")
    estimates = bop.read_results_csv(args.results)
    bop.split_dir(dataset, args.split)
    targets = scoring.resolve_targets(dataset, args.split, args.targets)
    warning = scoring.check_matches(estimates, targets, str(args.results))
    if warning:
        print(warning, file=sys.stderr)
    report = scoring.score_estimates(dataset, args.split, estimates, args.targets, sym_ids)
    print(scoring.format_table(report, scoring.symmetric_ids_of(dataset, sym_ids)))
    if args.out:
        bop.write_json(args.out, report)
        print(f"report written to {args.out}")
    return 0
