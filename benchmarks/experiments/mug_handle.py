"""The demo mug's handle: how often it is visible, and each mode's ADD-0.1d with and without it.

Usage::

    python benchmarks/experiments/mug_handle.py --dataset DEMO_DATA [--split test] \\
        --results network=<eval>/no_icp/so3pose_data-test.csv icp=<eval>/icp/... search=...

The handle is the mug model's yellow part (``so3pose.data.objects``). For each mug instance of
the split, 4000 points sampled evenly on the model surface are posed with the ground truth and
projected; a handle point is visible where it falls inside the instance's visible mask and the
depth there is within 4 mm of its own. Prints, for a few thresholds on the count of visible handle
points, the share of instances with the handle visible and each results file's ADD-0.1d on the
instances with and without it (a results file missing an instance counts it wrong).
"""

import argparse

import numpy as np
import trimesh

from so3pose.data import bop
from so3pose.data.bop_images import BopSplit
from so3pose.metrics import add

MUG = 4
HANDLE_RGB = (250, 200, 60)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", required=True, help="demo BOP dataset folder")
    p.add_argument("--split", default="test")
    p.add_argument("--results", nargs="+", required=True, metavar="NAME=CSV")
    args = p.parse_args()
    results = dict(a.split("=", 1) for a in args.results)
    m = bop.load_model(f"{args.dataset}/models", MUG)
    if m.vertex_colors is None:
        raise SystemExit(f"{args.dataset}/models: the mug model has no vertex colours")
    mesh = trimesh.Trimesh(m.vertices, m.faces, process=False)
    pts, face = trimesh.sample.sample_surface_even(mesh, 4000, seed=0)
    yellow = np.abs(m.vertex_colors.astype(int) - HANDLE_RGB).sum(1) < 30
    is_handle = yellow[m.faces].all(1)[face]
    diameter = bop.load_models_info(f"{args.dataset}/models/models_info.json")[MUG].diameter
    ests = {name: {(e.scene_id, e.im_id): e for e in bop.read_results_csv(path) if e.obj_id == MUG}
            for name, path in results.items()}  # fmt: skip
    split = BopSplit(args.dataset, args.split)
    rows = []
    for i in range(len(split)):
        f = split[i]
        H, W = f.depth.shape
        for inst in f.instances:
            if inst.obj_id != MUG:
                continue
            cam = pts @ inst.R.T + inst.t
            uvw = cam @ f.K.T
            u = np.round(uvw[:, 0] / uvw[:, 2]).astype(int)
            v = np.round(uvw[:, 1] / uvw[:, 2]).astype(int)
            inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
            seen = np.zeros(len(pts), bool)
            ui, vi = u[inside], v[inside]
            seen[inside] = inst.mask_visib[vi, ui] & (
                np.abs(f.depth[vi, ui] - cam[inside, 2]) < 0.004
            )
            row = {"handle": int((seen & is_handle).sum())}
            for name, by_image in ests.items():
                e = by_image.get((f.scene_id, f.im_id))
                row[name] = (
                    e is not None and add(e.R, e.t, inst.R, inst.t, m.vertices) < 0.1 * diameter
                )
            rows.append(row)
    print(f"{len(rows)} mug instances; handle share of the surface {100 * is_handle.mean():.1f} %")
    for thr in (0, 5, 20):
        shown = [r for r in rows if r["handle"] > thr]
        hidden = [r for r in rows if r["handle"] <= thr]
        print(
            f"more than {thr} handle points visible: {len(shown)} "
            f"({100 * len(shown) / len(rows):.0f} %)"
        )
        for name in ests:

            def pct(rs, name=name):
                return f"{100 * np.mean([r[name] for r in rs]):5.1f}" if rs else "  -  "

            print(
                f"  {name:8s} handle visible {pct(shown)} %  hidden {pct(hidden)} %  "
                f"all {pct(rows)} %"
            )


if __name__ == "__main__":
    main()
