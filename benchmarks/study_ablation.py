"""Ablation of the paper's Table 1 on the demo data, equal training budgets.

Trains ``baseline`` (non-equivariant point encoder), ``E`` (VN encoder, plain concatenation),
``E+F`` (+ E2I and the fusion modules) and ``E+F+S`` (+ SO3 loss) from scratch, each for the
same wall-clock budget with the ``so3pose demo --train-minutes`` recipe (batch 4, 1024 points,
RGB at 120x160, cosine LR), on the demo train split (uniform rotations, 3-5 objects, occlusion,
sensor noise), and evaluates each on the demo test split. Prints a markdown table.

Usage::

    python benchmarks/study_ablation.py --minutes 60            # the study (4 x 60 min + eval)
    python benchmarks/study_ablation.py --quick                 # smoke run (numbers meaningless)
"""

import argparse
from pathlib import Path

import study_common as sc

from so3pose.engine import demo

VARIANTS = ("baseline", "E", "E+F", "E+F+S")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sc.common_args(p, "so3pose_demo/study_ablation", minutes=60.0)
    p.add_argument("--variants", default=",".join(VARIANTS))
    args = p.parse_args()
    sc.apply_quick(args)
    out = Path(args.out)
    data = out / "data"
    demo.ensure_split(data, demo.SplitSpec("train", args.train_images, demo.TRAIN_SEED))
    demo.ensure_split(data, demo.SplitSpec("test", args.test_images, demo.TEST_SEED))
    rows, doc = [], {}
    for v in args.variants.split(","):
        run = out / "runs" / f"{v}_{args.minutes:g}min"
        res = sc.train_and_evaluate(data, run, v, args.minutes, {"test": (data, "test")},
                                    out / "eval" / v, args.icp, args.device,
                                    points=args.points)  # fmt: skip
        r = res["test"]
        row = [v, sc.n_params(run), sc.steps_of(run)]
        row += [float(r["no_icp"]["all"][k]) for k in sc.KEYS]
        if args.icp:
            row += [float(r["icp"]["all"][k]) for k in sc.KEYS]
        rows.append(row)
        doc[v] = r
    header = ["variant", "params", "steps"] + [f"{c}" for c in sc.COLS]
    if args.icp:
        header += [f"{c} +ICP" for c in sc.COLS]
    title = (f"Ablation, demo test split ({args.test_images} images), {args.minutes:g} min "
             f"training each, pooled over all instances")  # fmt: skip
    sc.save(out, "ablation", title + "\n\n" + sc.markdown(header, rows), doc)


if __name__ == "__main__":
    main()
