"""Experiment: the pose search with a colour test on its inliers, against the search as it is.

Usage::

    python benchmarks/experiments/search_colour.py --dataset DEMO_DATA --split val --out DIR \\
        [--run CHECKPOINT] [--max-chroma 0.06] [--frames 20]

Part 1 (``--frames`` frames): how well the rendered colour of a visible model point matches its
model colour. Each ground-truth instance's mesh vertices are posed and projected; where a vertex
is visible (inside the visible mask, depth within 3 mm), the L1 distance between the
chromaticities ``rgb / sum(rgb)`` of its pixel and of its vertex colour, against the same with
the vertex colours shuffled (what a wrong pose would see).

Part 2: ``so3pose evaluate --search`` of the run on the split (one process), with the search's
score (``so3pose.geometry.pose_search.pose_score``) counting an observed point as explained only
where its chromaticity is within ``--max-chroma`` of the nearest posed model point's vertex
colour (the observed colours from the batch's RGB image). The search itself is unchanged; the
per-object table goes to ``DIR/search/table.txt``.
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

import so3pose.engine.evaluate as evaluate_module
import so3pose.geometry.pose_search as pose_search
import so3pose.pose_refine as pose_refine
from so3pose.data import bop
from so3pose.data.bop_images import BopSplit
from so3pose.engine import demo
from so3pose.malloc import keep_freed_memory

SHIPPED = Path(__file__).resolve().parents[2] / "src" / "so3pose" / "assets" / "demo_small.pt"


def chroma(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) colours in 0-255 -> chromaticities (sum 1)."""
    c = np.asarray(rgb, float) + 1.0
    return c / c.sum(-1, keepdims=True)


def colour_agreement(data: str, split: str, n_frames: int, models: dict) -> None:
    frames = BopSplit(data, split)
    rng = np.random.default_rng(0)
    right: dict[int, list] = {o: [] for o in models}
    shuffled: dict[int, list] = {o: [] for o in models}
    for i in range(min(n_frames, len(frames))):
        f = frames[i]
        H, W = f.depth.shape
        for inst in f.instances:
            m = models[inst.obj_id]
            cam = m.vertices @ inst.R.T + inst.t
            uvw = cam @ f.K.T
            u = np.round(uvw[:, 0] / uvw[:, 2]).astype(int)
            v = np.round(uvw[:, 1] / uvw[:, 2]).astype(int)
            idx = np.flatnonzero((u >= 0) & (u < W) & (v >= 0) & (v < H))
            seen = inst.mask_visib[v[idx], u[idx]] & (
                np.abs(f.depth[v[idx], u[idx]] - cam[idx, 2]) < 0.003
            )
            idx = idx[seen]
            pix, own = chroma(f.rgb[v[idx], u[idx]]), chroma(m.vertex_colors[idx])
            right[inst.obj_id] += list(np.abs(pix - own).sum(1))
            shuffled[inst.obj_id] += list(np.abs(pix - own[rng.permutation(len(own))]).sum(1))
    print("chromaticity L1, rendered pixel vs vertex colour: median (true pose | shuffled)")
    for o in sorted(models):
        if right[o]:
            print(f"  object {o}: {np.median(right[o]):.3f} | {np.median(shuffled[o]):.3f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--out", required=True)
    p.add_argument("--run", default=str(SHIPPED))
    p.add_argument("--max-chroma", type=float, default=0.06)
    p.add_argument("--frames", type=int, default=20)
    args = p.parse_args()
    keep_freed_memory()
    torch.set_num_threads(1)
    infos = bop.load_models_info(Path(args.dataset) / "models" / "models_info.json")
    models = {o: bop.load_model(Path(args.dataset) / "models", o) for o in infos}
    colour_agreement(args.dataset, args.split, args.frames, models)
    trees = {o: cKDTree(m.vertices) for o, m in models.items()}
    state: dict = {}

    plain_frame = evaluate_module._evaluate_frame

    def frame_with_rgb(p_, index, batch):
        state["rgb"] = batch["rgb"][0].permute(1, 2, 0).numpy() * 255.0  # (h, w, 3)
        state["scale"] = batch["rgb"].shape[-1] / batch["depth"].shape[-1]
        return plain_frame(p_, index, batch)

    plain_score = pose_search.pose_score

    def colour_score(tree, model_obj, observed, R, t, depth, K, inlier_dist, margin, weight):
        q = np.matmul(observed[None] - t[:, None, :], R)
        d, j = tree.query(q.reshape(-1, 3), k=1, distance_upper_bound=inlier_dist)
        ok = np.isfinite(d)
        _, own = state["obs_tree"].query(observed)
        obs_col = np.tile(state["obs_col"][own], (len(R), 1))
        ok &= np.abs(state["model_col"][np.where(ok, j, 0)] - obs_col).sum(1) < args.max_chroma
        score = ok.reshape(len(R), -1).mean(1)
        if depth is not None and K is not None and weight > 0:
            score = score - weight * pose_search.free_space_violation(
                model_obj, R, t, depth, K, margin
            )
        return score

    plain_search = pose_refine.search_then_icp

    def colour_search(mpts, obs, R, t, dmap, Kd, iters, dist):
        if len(obs) < 3:
            return plain_search(mpts, obs, R, t, dmap, Kd, iters, dist)
        obj = min(trees, key=lambda o: float(trees[o].query(mpts[:50])[0].mean()))
        _, vert = trees[obj].query(pose_search.even_subset(mpts, pose_refine.SEARCH_MODEL))
        uvw = obs @ Kd.T
        rgb, s = state["rgb"], state["scale"]
        u = np.clip(np.round(uvw[:, 0] / uvw[:, 2] * s).astype(int), 0, rgb.shape[1] - 1)
        v = np.clip(np.round(uvw[:, 1] / uvw[:, 2] * s).astype(int), 0, rgb.shape[0] - 1)
        state.update(obs_tree=cKDTree(obs), obs_col=chroma(rgb[v, u]),
                     model_col=chroma(models[obj].vertex_colors[vert]))  # fmt: skip
        pose_search.pose_score = colour_score
        try:
            return plain_search(mpts, obs, R, t, dmap, Kd, iters, dist)
        finally:
            pose_search.pose_score = plain_score

    evaluate_module._evaluate_frame = frame_with_rgb
    pose_refine.search_then_icp = colour_search
    demo.evaluate_modes(Path(args.run), Path(args.dataset), Path(args.out), device="cpu",
                        split=args.split, modes=("search",), jobs=1)  # fmt: skip
    print((Path(args.out) / "search" / "table.txt").read_text())


if __name__ == "__main__":
    main()
