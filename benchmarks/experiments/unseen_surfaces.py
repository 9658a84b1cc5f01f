"""Which uniform-pose crops an upright-trained crop network gets wrong: those that show surfaces
no upright training view showed.

An object resting upright on a table and seen from 20-80 degrees above it hardly ever shows the
surfaces that face down in its own frame. A uniform rotation of the same object does, about half
the time; an equivariant network maps rotated copies of the views it was trained on, not surfaces
it never saw. This script scores a stage-2 file on the ground-truth crops of a split (true
visible masks, one crop per instance, the crop network alone: no stage 1) and splits the
instances by the share of their crop points whose normal, turned into the object frame, points
down (``n_z < -0.5``, tilted more than 30 degrees below the horizontal: on an object resting
upright these face the table, and the upright test crops hardly contain them).

Usage::

    python benchmarks/experiments/unseen_surfaces.py --stage2 RUN/stage2.pt \\
        --data DATA --split test --out OUT [--bins 0.05,0.2]

Prints, per object, ADD(-S)-0.1d (%) of all crops and of each bin of the down-facing share,
with the instance counts; writes the table to ``OUT/unseen_surfaces.md`` and the per-crop rows
to ``OUT/unseen_surfaces.csv``.
"""

import argparse
import csv
import itertools
import sys
from pathlib import Path

import numpy as np
import torch

from so3pose.data import bop
from so3pose.data.crop_cache import CropSet, build_crop_cache
from so3pose.engine.train_crops import CropObjects, crop_poses
from so3pose.errors import So3poseError
from so3pose.stage2 import load_crop_stage

DOWN_NZ = -0.5
"""A crop point is on a down-facing surface when its object-frame normal has ``z`` below this."""


def crop_rows(stage_file: Path, data: Path, split: str, cache: Path) -> list[dict]:
    """Per ground-truth crop of ``data/split``: object id, ADD(-S) error / diameter, the share
    of its points on down-facing surfaces (object frame), the rotation error (degrees)."""
    stage = load_crop_stage(stage_file)
    if len(stage.parts) != 1:
        raise So3poseError(f"--stage2 {stage_file}: holds several networks; give one part's file")
    stage = stage.parts[0]
    kp = {int(o): np.asarray(v) for o, v in stage.keypoints.items()}
    build_crop_cache(data, split, kp, cache, per_instance=1, seg_noise=0, store=256, seed=1)
    crops = CropSet.load(cache, stage.obj_ids)
    infos = bop.load_models_info(data / "models" / "models_info.json")
    ids = sorted(int(o) for o in stage.obj_ids)
    objects = CropObjects(ids, kp, {o: bop.load_model(data / "models", o).vertices for o in ids},
                          {o: infos[o] for o in ids})  # fmt: skip
    m = stage.n_points
    normals = crops.normals[:, :m].numpy().astype(np.float64)  # the points crop_poses scores
    rows = []
    for i, (o, err, R) in enumerate(crop_poses(stage.net, crops, objects, m)):
        R_gt = crops.R[i]
        n_obj = normals[i] @ R_gt  # rows: R_gt^T n
        cos = np.clip((np.trace(R @ R_gt.T) - 1) / 2, -1, 1)
        rows.append({"obj_id": o, "add_err_d": err / infos[o].diameter,
                     "down_share": float((n_obj[:, 2] < DOWN_NZ).mean()),
                     "rot_err_deg": float(np.degrees(np.arccos(cos)))})  # fmt: skip
    return rows


def table(rows: list[dict], bins: list[float]) -> str:
    """Markdown: per object, ADD(-S)-0.1d of all crops and per bin of the down-facing share."""
    edges = [0.0, *bins, 1.01]
    names = [f"down {100 * a:.0f}-{100 * b:.0f} %" if b <= 1 else f"down >= {100 * a:.0f} %"
             for a, b in itertools.pairwise(edges)]  # fmt: skip
    head = "| object | all | " + " | ".join(names) + " |\n|---|" + "---:|" * (len(names) + 1)
    lines = [head]
    for o in sorted({r["obj_id"] for r in rows}):
        q = [r for r in rows if r["obj_id"] == o]
        cells = [f"{100 * np.mean([r['add_err_d'] < 0.1 for r in q]):.1f} ({len(q)})"]
        for a, b in itertools.pairwise(edges):
            sel = [r for r in q if a <= r["down_share"] < b]
            hit = 100 * np.mean([r["add_err_d"] < 0.1 for r in sel]) if sel else float("nan")
            cells.append(f"{hit:.1f} ({len(sel)})" if sel else "- (0)")
        lines.append(f"| {o} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage2", required=True, help="a stage-2 file of one crop network")
    ap.add_argument("--data", required=True, help="BOP dataset folder")
    ap.add_argument("--split", default="test")
    ap.add_argument("--out", required=True)
    ap.add_argument("--bins", default="0.05,0.2", help="edges of the down-facing share bins")
    args = ap.parse_args()
    torch.set_num_threads(1)
    try:
        bins = [float(x) for x in args.bins.split(",")]
        stage_file, data, out = Path(args.stage2), Path(args.data), Path(args.out)
        if not stage_file.is_file():
            raise So3poseError(f"--stage2 {stage_file}: file not found")
        out.mkdir(parents=True, exist_ok=True)
        rows = crop_rows(stage_file, data, args.split, out / f"crops_{args.split}.npz")
        with open(out / "unseen_surfaces.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        text = table(rows, bins)
        (out / "unseen_surfaces.md").write_text(text + "\n")
        print(text)
    except ValueError:
        sys.exit(f"unseen_surfaces: error: --bins {args.bins!r}: expected numbers like 0.05,0.2")
    except So3poseError as e:
        sys.exit(f"unseen_surfaces: error: {e}")


if __name__ == "__main__":
    main()
