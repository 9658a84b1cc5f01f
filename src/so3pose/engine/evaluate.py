"""``so3pose evaluate``: a trained model (or the oracle) over a BOP split.

Writes into ``--out``:
    ``so3pose_<dataset>-<split>.csv``  BOP results (per-image time in s), rewritten atomically
                                       every ``FLUSH_EVERY`` frames while it runs (streaming);
    ``report.json``                    the score report (``so3pose.scoring``, DESIGN §6);
    ``table.txt``                      the per-object table (also printed);
    ``accuracy.png``                   accuracy vs threshold for ADD-S and ADD(-S);
    ``overlays/<scene>_<im>.png``      ground truth (left) and estimates (right), first frames;
    ``eval_config.json``               the resolved evaluation settings.

Time per image: network forward + voting + fitting (+ ICP) of that image, excluding data
loading; CUDA is synchronised before the clock is read.
"""

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from so3pose.config import EvalConfig
from so3pose.engine.logging_utils import write_json_atomic
from so3pose.errors import So3poseError

FLUSH_EVERY = 25


def _targets_path(cfg: EvalConfig) -> Path | None:
    if cfg.targets is not None:
        if not Path(cfg.targets).is_file():
            raise So3poseError(f"--targets: file not found: {cfg.targets}")
        return Path(cfg.targets)
    default = Path(cfg.dataset) / "test_targets_bop19.json"
    return default if cfg.split.startswith("test") and default.is_file() else None


def _overlay(batch: dict[str, Any], poses, est) -> np.ndarray:
    from so3pose.viz import draw_overlay

    rgb = (batch["rgb"][0].permute(1, 2, 0).cpu().numpy() * 255.0).round().astype(np.uint8)
    K = batch["K"][0].cpu().numpy().astype(np.float64)
    gt = [(g.obj_id, g.R, g.t, 1.0) for g in batch["gt"][0] if g.obj_id in est.obj_ids]
    left = draw_overlay(rgb, K, gt, est.model_points)
    right = draw_overlay(rgb, K, poses, est.model_points)
    sep = np.full((rgb.shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([left, sep, right], axis=1)


def evaluate(cfg: EvalConfig) -> dict[str, Any]:
    """Run the evaluation; returns the score report."""
    from tqdm import tqdm

    from so3pose import scoring
    from so3pose.data import bop
    from so3pose.data.bop_images import BopSplit
    from so3pose.data.dataset import PoseDataset, collate
    from so3pose.viz import plot_accuracy_curves, save_image

    dataset = Path(cfg.dataset)
    if not dataset.is_dir():
        raise So3poseError(f"--dataset: folder not found: {dataset}")
    out = Path(cfg.out)
    targets = _targets_path(cfg)
    from so3pose.runtime_onnx import load_estimator

    est = load_estimator(cfg.run, cfg.device, cfg.backend, cfg.onnx)
    split = BopSplit(dataset, cfg.split, targets_path=targets)
    data = PoseDataset(
        [split],
        est.obj_ids,
        est.keypoints_dict,
        est.n_points,
        augment=False,
        seed=est.seed,
        image_scale=est.image_scale,
        depth_fill=est.depth_fill,
        with_depth=cfg.search,
    )
    n_frames = len(data) if cfg.max_frames is None else min(len(data), cfg.max_frames)
    subset = torch.utils.data.Subset(data, list(range(n_frames)))
    loader = DataLoader(subset, batch_size=1, shuffle=False, num_workers=cfg.workers,
                        collate_fn=collate)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "eval_config.json", dataclasses.asdict(cfg) | {"targets": str(targets)})
    csv_path = out / f"so3pose_{dataset.resolve().name}-{cfg.split}.csv"
    estimates: list[bop.PoseEstimate] = []
    n_skipped, times = 0, []
    cuda = est.device.type == "cuda"
    for i, batch in enumerate(tqdm(loader, total=n_frames, desc="evaluate", unit="img")):
        if batch["batch_size"] == 0:
            n_skipped += 1
            continue
        batch = {k: v.to(est.device) if torch.is_tensor(v) else v for k, v in batch.items()}
        if cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        poses = est.poses_for_batch(batch, icp=cfg.icp, oracle=cfg.oracle, search=cfg.search)[0]
        if cuda:
            torch.cuda.synchronize()
        dt = time.perf_counter() - t0
        times.append(dt)
        sid, iid = int(batch["scene_id"][0]), int(batch["im_id"][0])
        for obj_id, R, t, score in poses:
            estimates.append(bop.PoseEstimate(sid, iid, int(obj_id), float(score), R, t, dt))
        if i < cfg.n_overlays:
            save_image(out / "overlays" / f"{sid:06d}_{iid:06d}.png", _overlay(batch, poses, est))
        if (i + 1) % FLUSH_EVERY == 0:
            bop.write_results_csv(csv_path, estimates)
    bop.write_results_csv(csv_path, estimates)
    sym = scoring.symmetric_ids_of(dataset, cfg.symmetric_ids)
    report, errors = scoring.score_estimates_with_errors(
        dataset, cfg.split, estimates, targets, sym
    )
    report_out = dict(report)
    write_json_atomic(out / "report.json", report_out)
    table = scoring.format_table(report, sym)
    (out / "table.txt").write_text(table + "\n")
    title = f"{dataset.name}/{cfg.split}" + (" (oracle)" if cfg.oracle else "")
    curves = {k: errors[k] for k in ("ADD-S", "ADD(-S)")}
    plot_accuracy_curves(curves, out / "accuracy.png", title=title)
    print(table)
    mean_ms = 1000.0 * float(np.mean(times)) if times else float("nan")
    print(f"{len(times)} images ({n_skipped} skipped: too little depth or unreadable), "
          f"{len(estimates)} estimates, {mean_ms:.1f} ms/image; results in {out}")  # fmt: skip
    return report
