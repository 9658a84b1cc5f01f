"""Rotation generalisation: train on upper-hemisphere views, test on uniform SO(3) rotations.

The training split is rendered with ``--rotations upper`` (objects upright with a uniform yaw,
seen from 20-80 deg above the table, as LineMOD's training views); two test splits: ``upper``
(in distribution) and ``uniform`` (object rotations Haar-uniform on SO(3)). Each variant is
trained with the ``so3pose demo --train-minutes`` recipe for the same budget; the table gives
ADD(-S)-0.1d on both and the share kept (uniform / upper). SO(3)-equivariance should pay here:
the issue's bar is that ``E+F+S`` keeps >= 80 %.

Usage::

    python benchmarks/study_rotation.py --minutes 60
    python benchmarks/study_rotation.py --variants baseline,E+F+S,E --quick
"""

import argparse
from pathlib import Path

import study_common as sc

from so3pose.engine import demo


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sc.common_args(p, "so3pose_demo/study_rotation", minutes=60.0)
    p.add_argument("--variants", default="baseline,E+F+S")
    args = p.parse_args()
    sc.apply_quick(args)
    out = Path(args.out)
    upper, uniform = out / "data_upper", out / "data_uniform"
    spec = demo.SplitSpec
    demo.ensure_split(upper, spec("train", args.train_images, demo.TRAIN_SEED, rotations="upper"))
    demo.ensure_split(upper, spec("test", args.test_images, demo.TEST_SEED, rotations="upper"))
    demo.ensure_split(uniform, spec("test", args.test_images, demo.TEST_SEED))
    tests = {"upper": (upper, "test"), "uniform": (uniform, "test")}
    rows, doc = [], {}
    for v in args.variants.split(","):
        run = out / "runs" / f"{v}_{args.minutes:g}min"
        res = sc.train_and_evaluate(upper, run, v, args.minutes, tests, out / "eval" / v,
                                    args.icp, args.device, points=args.points)  # fmt: skip
        mode = "icp" if args.icp else "no_icp"
        a = float(res["upper"][mode]["all"]["add_s_01d"])
        b = float(res["uniform"][mode]["all"]["add_s_01d"])
        kept = 100.0 * b / a if a > 0 else float("nan")
        auc_a = float(res["upper"][mode]["all"]["adds_auc"])
        auc_b = float(res["uniform"][mode]["all"]["adds_auc"])
        rows.append([v, sc.steps_of(run), a, b, b - a, kept, auc_a, auc_b])
        doc[v] = res
    header = ["variant", "steps", "ADD(-S)-0.1d upper (in-dist.)", "ADD(-S)-0.1d uniform SO(3)",
              "drop", "kept %", "ADD-S AUC upper", "ADD-S AUC uniform"]  # fmt: skip
    title = (
        f"Rotation generalisation ({'with' if args.icp else 'without'} ICP), train: upper "
        f"views, {args.minutes:g} min each; test: {args.test_images} images per split"
    )
    sc.save(out, "rotation", title + "\n\n" + sc.markdown(header, rows), doc)


if __name__ == "__main__":
    main()
