"""A/B of the pose-search settings: network / ICP / search on N frames of a demo split.

Usage (settings from environment variables, defaults = the library defaults)::

    DS=/path/to/demo/data SPLIT=train S0=0 NH=1024 CP=30 CI=4 MID=48 MI=4 MP=100 KEEP=4 \\
        CD=0.05 FSW=1 DEPTH=0.9 DLD=0.04 INL=0.01 NPTS=1024 \\
        python benchmarks/experiments/search_ab.py CHECKPOINT 30

Prints ADD(-S)-0.1d (percent, one estimate per object, scored on the checkpoint's 4000 surface
samples, ADD-S for its symmetric objects) of the network's poses, plain ICP and the search, and
the search's median time per object (docs/accuracy.md, "The model-based pose search").
"""

import os
import sys
import time

import numpy as np
import torch

from so3pose import Estimator
from so3pose.data.bop_images import BopSplit
from so3pose.geometry.icp import icp
from so3pose.geometry.pose_search import even_subset, search_pose
from so3pose.metrics import add_s
from so3pose.pose import DENSE_LABEL_DIST, dense_labels, labels_from_logits, poses_for_batch


def env(name: str, default: float) -> float:
    return float(os.environ.get(name, default))


def main() -> None:
    torch.set_num_threads(1)
    torch.set_grad_enabled(False)
    est = Estimator.from_checkpoint(sys.argv[1], device="cpu")
    est.n_points = int(env("NPTS", est.n_points))  # points per frame (default: as trained)
    n, s0 = int(sys.argv[2]), int(env("S0", 0))
    split = BopSplit(os.environ.get("DS", "so3pose_demo/data"), os.environ.get("SPLIT", "test"))
    settings = dict(n_hypotheses=int(env("NH", 1024)), coarse_points=int(env("CP", 30)),
                    keep=int(env("KEEP", 4)), coarse_corr_dist=env("CD", 0.05),
                    coarse_iters=int(env("CI", 4)), free_space_weight=env("FSW", 1.0),
                    centre_depth=env("DEPTH", 0.9), mid_keep=int(env("MID", 48)),
                    mid_iters=int(env("MI", 4)), mid_points=int(env("MP", 100)),
                    inlier_dist=env("INL", 0.01))  # fmt: skip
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
        dense, dense_lab = dense_labels(pts, labels, f.depth, f.K, env("DLD", DENSE_LABEL_DIST))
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
