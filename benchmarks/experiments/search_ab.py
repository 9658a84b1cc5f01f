"""A/B of the pose-search settings: network / ICP / search on N frames of a demo split.

Usage (``--help`` lists the search settings; their defaults are the library defaults)::

    python benchmarks/experiments/search_ab.py CHECKPOINT 30 --dataset DEMO_DATA --split train \\
        [--start 0] [--points 1024] [--hypotheses 1024] [--coarse-points 30] ...

Prints ADD(-S)-0.1d (percent, one estimate per object, scored on the checkpoint's 4000 surface
samples, ADD-S for its symmetric objects) of the network's poses, plain ICP and the search, and
the search's median time per object (docs/experiments.md, "The model-based pose search").
"""

import argparse
import time

import numpy as np
import torch

from so3pose import Estimator
from so3pose.data.bop_images import BopSplit
from so3pose.geometry.icp import icp
from so3pose.geometry.pose_search import even_subset, search_pose
from so3pose.metrics import add_s
from so3pose.pose import DENSE_LABEL_DIST, dense_labels, labels_from_logits, poses_for_batch

SEARCH_OPTIONS = (  # option, search_pose keyword, type, default, help
    ("--hypotheses", "n_hypotheses", int, 1024, "starting rotations"),
    ("--coarse-points", "coarse_points", int, 30, "observed points used until the ranking"),
    ("--keep", "keep", int, 4, "hypotheses refined by the fine ICP after the ranking"),
    ("--coarse-corr-dist", "coarse_corr_dist", float, 0.05,
     "pair distance of the first coarse ICP iteration, m"),
    ("--coarse-iters", "coarse_iters", int, 4, "ICP iterations of every hypothesis"),
    ("--free-space-weight", "free_space_weight", float, 1.0, "weight of the free-space term"),
    ("--centre-depth", "centre_depth", float, 0.9,
     "object centre behind the observed points' mean, x the model's mean radius"),
    ("--mid-keep", "mid_keep", int, 48, "hypotheses kept for the middle stage (0: none)"),
    ("--mid-iters", "mid_iters", int, 4, "ICP iterations of the middle stage"),
    ("--mid-points", "mid_points", int, 100, "observed points of the middle stage"),
    ("--inlier-dist", "inlier_dist", float, 0.01, "an observed point is explained within, m"),
)  # fmt: skip


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint", help="run folder or checkpoint file")
    p.add_argument("n_frames", type=int, help="frames to evaluate")
    p.add_argument("--dataset", default="so3pose_demo/data",
                   help="BOP dataset folder (so3pose_demo/data)")  # fmt: skip
    p.add_argument("--split", default="test", help="split of the dataset (test)")
    p.add_argument("--start", type=int, default=0, metavar="I", help="first frame index (0)")
    p.add_argument("--points", type=int, default=None, metavar="N",
                   help="points sampled per frame (default: as trained)")  # fmt: skip
    p.add_argument("--dense-label-dist", type=float, default=DENSE_LABEL_DIST, metavar="M",
                   help=f"a depth pixel takes the label of the nearest sampled point within "
                   f"this distance, m ({DENSE_LABEL_DIST})")  # fmt: skip
    g = p.add_argument_group("search settings (so3pose.geometry.pose_search.search_pose)")
    for flag, dest, typ, default, text in SEARCH_OPTIONS:
        g.add_argument(flag, dest=dest, type=typ, default=default, metavar=typ.__name__.upper(),
                       help=f"{text} ({default})")  # fmt: skip
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    torch.set_grad_enabled(False)
    est = Estimator.from_checkpoint(args.checkpoint, device="cpu")
    if args.points is not None:
        est.n_points = args.points  # points per frame (default: as trained)
    n, s0 = args.n_frames, args.start
    split = BopSplit(args.dataset, args.split)
    settings = {dest: getattr(args, dest) for _, dest, *_ in SEARCH_OPTIONS}
    sym = set(est.symmetric_ids)
    ok: dict[str, list[bool]] = {"network": [], "icp": [], "search": []}
    per_object: dict[int, list[bool]] = {}
    times = []
    for i in range(s0, s0 + n):
        f = split[i]
        batch = est.frame_batch(f.rgb, f.depth, f.K)
        out = est.network_outputs(batch)
        poses = poses_for_batch(batch, out, est.kp_model, est.cls_to_obj)[0]
        labels = labels_from_logits(out["seg_logits"][0])[0].numpy()
        pts = batch["points"][0].double().numpy()
        dense, dense_lab = dense_labels(pts, labels, f.depth, f.K, args.dense_label_dist)
        gt = {x.obj_id: x for x in f.instances}
        for obj, R, t, _ in poses:
            if obj not in gt:
                continue
            c = next(k for k, v in est.cls_to_obj.items() if v == obj)
            obs = dense[dense_lab == c]
            obs = even_subset(obs, 150)
            mp = est.model_points[obj]
            g = gt[obj]

            def good(R_, t_, mp=mp, g=g, obj=obj):
                return add_s(R_, t_, g.R, g.t, mp, obj in sym) < 0.1 * est.diameters[obj]

            ok["network"].append(good(R, t))
            ok["icp"].append(good(*icp(mp, obs, R, t)[:2]))
            t0 = time.perf_counter()
            R_s, t_s, _ = search_pose(even_subset(mp, 500), obs, R, t, f.depth, f.K,
                                      **settings)  # fmt: skip
            times.append(time.perf_counter() - t0)
            ok["search"].append(good(R_s, t_s))
            per_object.setdefault(obj, []).append(ok["search"][-1])
    for name, v in ok.items():
        print(f"{name:8s} n {len(v)}  ADD(-S)-0.1d {100 * np.mean(v):.1f} %")
    print("search per object: " + "  ".join(
        f"{o}: {100 * np.mean(v):.0f}" for o, v in sorted(per_object.items())))  # fmt: skip
    print(f"search   {1000 * np.median(times):.1f} ms/object (median)")


if __name__ == "__main__":
    main()
