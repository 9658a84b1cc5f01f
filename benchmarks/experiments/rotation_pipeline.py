"""Rotation generalisation of stage 2 in the full pipeline: upright-trained crop networks behind
one stage-1 network, on an upright and on a uniform-SO(3) test split.

Stage 1 only segments and centres here (its keypoint offsets are replaced by the crop network's
wherever an object has a crop), so the difference between the two test splits is the crop
network's: trained on crops of upright objects seen from above, does it still find the rotation
of objects in any orientation? Each ``--stage2 NAME=FILE`` (a stage-2 checkpoint, e.g. written by
``export_crop_stage.py`` from a ``learned_rotations.py --data <upright split>`` run) is attached
to a copy of ``--stage1`` and evaluated (network alone, no ICP) on both splits; the table gives
ADD(-S)-0.1d on each, the share kept (uniform / upright), and the same over the asymmetric
objects only.

Usage::

    python benchmarks/experiments/rotation_pipeline.py --upright DATA_UP --uniform DATA_UNI \\
        --stage2 canon=canon.stage2.pt plain=plain.stage2.pt --out OUT

``DATA_UP``: demo splits rendered with ``demo.SplitSpec(..., rotations="upper")`` (train 1000
seed 0 for the crop networks, test 200 seed 1); ``DATA_UNI``: the demo test split (uniform).
"""

import argparse
import json
import shutil
import sys
from pathlib import Path

from so3pose.engine import demo
from so3pose.errors import So3poseError


def _table(results: dict[str, dict[str, dict]], sym: set[str]) -> str:
    head = ("| crop network | upright | uniform SO(3) | kept | asymmetric: upright | uniform "
            "| kept |\n|---|---:|---:|---:|---:|---:|---:|")  # fmt: skip
    lines = [head]
    for name, res in results.items():
        a, b = (float(res[s]["mean"]["add_s_01d"]) for s in ("upright", "uniform"))
        asym = [k for k in res["upright"]["per_object"] if k not in sym]
        aa, ab = (
            sum(float(res[s]["per_object"][k]["add_s_01d"]) for k in asym) / max(len(asym), 1)
            for s in ("upright", "uniform")
        )
        lines.append(f"| {name} | {a:.1f} | {b:.1f} | {100 * b / a:.0f} % | {aa:.1f} | "
                     f"{ab:.1f} | {100 * ab / aa:.0f} % |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--upright", required=True, help="dataset with the upright 'test' split")
    ap.add_argument("--uniform", required=True, help="dataset with the uniform 'test' split")
    ap.add_argument("--stage2", nargs="+", required=True, metavar="NAME=FILE")
    ap.add_argument("--stage1", default=None, help="stage-1 checkpoint (default: the shipped)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--jobs", type=int, default=2, help="evaluation processes (same results)")
    args = ap.parse_args()
    try:
        stage1 = Path(args.stage1) if args.stage1 else demo.shipped_checkpoint()
        if stage1 is None or not stage1.is_file():
            raise So3poseError(f"--stage1: not found: {args.stage1}")
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        results = {}
        for item in args.stage2:
            name, sep, file = item.partition("=")
            if not sep or not Path(file).is_file():
                raise So3poseError(f"--stage2 {item!r}: expected NAME=FILE of an existing file")
            ckpt = out / f"{name}.pt"
            shutil.copyfile(stage1, ckpt)
            shutil.copyfile(file, out / f"{name}.stage2.pt")  # attached beside the checkpoint
            results[name] = {
                split: demo.evaluate_modes(
                    ckpt,
                    Path(data),
                    out / "eval" / name / split,
                    device="cpu",
                    n_overlays=0,
                    modes=("no_icp",),
                    jobs=args.jobs,
                )["no_icp"]
                for split, data in (("upright", args.upright), ("uniform", args.uniform))
            }
        from so3pose import scoring

        sym = {str(s) for s in scoring.symmetric_ids_of(Path(args.uniform))}
        table = _table(results, sym)
        (out / "rotation_pipeline.md").write_text(table + "\n")
        (out / "rotation_pipeline.json").write_text(json.dumps(results, indent=1) + "\n")
        print(table)
    except So3poseError as e:
        sys.exit(f"rotation_pipeline: error: {e}")


if __name__ == "__main__":
    main()
