"""LM-O objects: the same pipeline on renders of the 8 real Occlusion-LineMOD meshes.

Renders the meshes of ``../shared/data/lmo_models`` (BOP LM-O models, not part of the project)
into a train split and an occluded test split (3-5 LM-O objects per image, YCB-V meshes as
clutter when ``../shared/data/ycbv_models`` is there, sensor noise; ``--test-occluders A-B``
puts A-B more of them in front of the LM-O objects, in a split named ``test_occluded``),
trains ``small`` with the ``so3pose demo --train-minutes`` recipe, and prints ADD(-S)-0.1d per
object in the layout of the paper's Occlusion-LineMOD table (eggbox and glue symmetric, as the
paper).

Usage::

    python benchmarks/study_lmo.py --minutes 60
    python benchmarks/study_lmo.py --minutes 60 --test-occluders 2-3   # heavier occlusion
    python benchmarks/study_lmo.py --quick
"""

import argparse
from pathlib import Path

import study_common as sc

from so3pose.engine import demo

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox*", 11: "glue*",
         12: "holepuncher"}  # fmt: skip
SYMMETRIC = (10, 11)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sc.common_args(p, "so3pose_demo/study_lmo", minutes=60.0)
    p.add_argument("--models", default=str(SHARED / "lmo_models" / "models"))
    p.add_argument("--model", default="small")
    p.add_argument(
        "--test-occluders",
        default="0-0",
        metavar="A-B",
        help="clutter objects set in front of the LM-O objects in each test image (split "
        "'test_occluded'; 0-0: the plain 'test' split)",
    )
    p.add_argument(
        "--sensor",
        default="gaussian",
        choices=("gaussian", "structured-light"),
        help="depth noise model of the renders (so3pose synth --sensor)",
    )
    args = p.parse_args()
    try:
        occluders = tuple(int(v) for v in args.test_occluders.split("-"))
    except ValueError:
        occluders = ()
    if len(occluders) != 2 or not 0 <= occluders[0] <= occluders[1]:
        raise SystemExit(f"--test-occluders {args.test_occluders!r}: expected A-B, e.g. 2-3")
    sc.apply_quick(args)
    models = Path(args.models).resolve()
    if not (models / "models_info.json").is_file():
        raise SystemExit(f"LM-O models not found: {models} (needs ../shared/data)")
    ycbv = (SHARED / "ycbv_models").resolve()
    clutter = str(ycbv) if (ycbv / "models_info.json").is_file() else None
    out = Path(args.out)
    data = out / "data"
    common = dict(objects=str(models), distractors=clutter, sensor=args.sensor)
    demo.ensure_split(data, demo.SplitSpec("train", args.train_images, demo.TRAIN_SEED, **common))
    test = "test_occluded" if occluders[1] > 0 else "test"
    occl = dict(occluders=occluders) if occluders[1] > 0 else {}
    demo.ensure_split(
        data, demo.SplitSpec(test, args.test_images, demo.TEST_SEED, **common, **occl)
    )
    run = out / "runs" / f"{args.model}_{args.minutes:g}min"
    tests = {test: (data, test)}
    res = sc.train_and_evaluate(data, run, args.model, args.minutes, tests, out / "eval",
                                args.icp, args.device, args.search,
                                points=args.points)[test]  # fmt: skip
    modes = ["no_icp"] + (["icp"] if args.icp else []) + (["search"] if args.search else [])
    suffix = {"no_icp": "", "icp": " +ICP", "search": " +search"}
    header = ["Object"] + [f"ADD(-S)-0.1d{suffix[m]}" for m in modes]
    rows = []
    for obj_id, name in NAMES.items():
        r = [res[m]["per_object"].get(str(obj_id)) for m in modes]
        rows.append([name] + [float(x["add_s_01d"]) if x else "-" for x in r])
    rows.append(["MEAN"] + [float(res[m]["mean"]["add_s_01d"]) for m in modes])
    title = (f"LM-O meshes, rendered occluded test split '{test}' ({args.test_images} images), "
             f"{args.model} trained {args.minutes:g} min on {args.train_images} renders "
             f"(paper, real LM-O images: 68.4 mean)")  # fmt: skip
    sc.save(out, "lmo", title + "\n\n" + sc.markdown(header, rows), res)


if __name__ == "__main__":
    main()
