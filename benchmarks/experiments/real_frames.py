"""Poses of models trained on renders, drawn on real RGB-D frames without ground truth.

For each run and refinement mode, every frame of ``--frames`` (``NNNNNN-color.png`` and
``NNNNNN-depth.png``, the layout of ``../shared/data/ycbv_real_rgbd_nogt``) goes through
:class:`so3pose.Estimator`; the overlays (model points and axes at the estimated poses) are
written one per frame and mode, and as one contact sheet per run (rows: frames, columns:
modes), with the poses as JSON. Whether a pose sits on its object is for a person to judge on
the sheets: these frames carry no ground truth.

``--scale 0.5`` runs the network on the frames halved (colour by area averaging, depth by the
mean of the valid pixels of each 2x2 block, intrinsics halved about pixel centres), for runs
trained on renders at half the camera's resolution. ``--colour grey`` also runs every mode with
the colour image replaced by flat grey (128), as ``train --rgb-dropout`` shows the networks in
training: the poses from the depth alone.

    python benchmarks/experiments/real_frames.py --frames <shared>/ycbv_real_rgbd_nogt \\
        --K 1066.778,1067.487,312.9869,241.3109 --depth-scale 0.1 --scale 0.5 \\
        --run before=<runA> --run after=<runB> --out <dir>
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

MODES = {"network": {}, "icp": {"icp": True}, "search": {"search": True}}


def halve(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray):
    """The frame at half resolution: ``(H/2, W/2, 3)`` uint8, ``(H/2, W/2)`` metres, ``K``.

    Depth: the mean of each 2x2 block's valid pixels (0 where none is valid), so that holes
    do not blend into surfaces. K: pixel (u, v) covers [u, u+1) x [v, v+1), so a coordinate
    halves exactly: fx, fy, cx, cy all halve.
    """
    import cv2

    H, W = depth.shape[0] // 2 * 2, depth.shape[1] // 2 * 2
    small = cv2.resize(rgb[:H, :W], (W // 2, H // 2), interpolation=cv2.INTER_AREA)
    blocks = depth[:H, :W].reshape(H // 2, 2, W // 2, 2).astype(np.float64)
    valid = (blocks > 0).sum((1, 3))
    d = np.where(valid > 0, blocks.sum((1, 3)) / np.maximum(valid, 1), 0.0)
    K2 = np.asarray(K, np.float64).copy()
    K2[:2] *= 0.5
    return np.ascontiguousarray(small), d.astype(np.float32), K2


def frames(folder: Path) -> list[tuple[str, Path, Path]]:
    """``(name, colour, depth)`` of each ``NNNNNN-color.png`` with its ``-depth.png``."""
    out = []
    for c in sorted(folder.glob("*-color.png")):
        d = c.with_name(c.name.replace("-color", "-depth"))
        if d.is_file():
            out.append((c.name.split("-")[0], c, d))
    if not out:
        sys.exit(f"--frames {folder}: no NNNNNN-color.png with its -depth.png")
    return out


def sheet(rows: list[list[np.ndarray]], labels: list[str], names: list[str]) -> np.ndarray:
    """Contact sheet: one row per frame, one column per mode, labelled."""
    import cv2

    h, w = rows[0][0].shape[:2]
    top = 18
    out = np.full((top + h * len(rows), w * len(rows[0]), 3), 255, np.uint8)
    for j, label in enumerate(labels):
        cv2.putText(out, label, (j * w + 4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)  # fmt: skip
    for i, row in enumerate(rows):
        for j, img in enumerate(row):
            out[top + i * h : top + (i + 1) * h, j * w : (j + 1) * w] = img
        cv2.putText(out, names[i], (4, top + i * h + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", required=True, type=Path)
    ap.add_argument("--K", required=True, help="fx,fy,cx,cy of the frames, pixels")
    ap.add_argument("--depth-scale", type=float, default=1.0, help="mm per raw depth unit")
    ap.add_argument("--scale", type=float, default=1.0, choices=(1.0, 0.5))
    ap.add_argument("--run", action="append", required=True, metavar="LABEL=RUN")
    ap.add_argument("--modes", default="network,icp,search")
    ap.add_argument("--colour", default="rgb", help="rgb, grey or rgb,grey")
    ap.add_argument("--max-depth", type=float, default=None, help="as predict --max-depth (m)")
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args()

    from so3pose.engine.predict import parse_K, pose_dicts, read_depth, read_rgb
    from so3pose.estimator import Estimator
    from so3pose.viz import draw_overlay, save_image

    modes = [m for m in args.modes.split(",") if m]
    if bad := [m for m in modes if m not in MODES]:
        sys.exit(f"--modes: unknown {bad} (choose from {', '.join(MODES)})")
    colours = [c for c in args.colour.split(",") if c]
    if bad := [c for c in colours if c not in ("rgb", "grey")]:
        sys.exit(f"--colour: unknown {bad} (rgb, grey)")
    columns = [(m, c) for c in colours for m in modes]
    labels = [m if c == "rgb" else f"{m}, grey" for m, c in columns]
    K = parse_K(args.K)
    inputs = []
    for name, c, d in frames(args.frames):
        rgb, depth, Kf = read_rgb(c), read_depth(d, args.depth_scale), K
        if args.scale == 0.5:
            rgb, depth, Kf = halve(rgb, depth, K)
        inputs.append((name, rgb, depth, Kf))
    args.out.mkdir(parents=True, exist_ok=True)
    record: dict = {"frames": str(args.frames.name), "scale": args.scale,
                    "max_depth": args.max_depth, "runs": {}}  # fmt: skip
    for spec in args.run:
        label, _, run = spec.partition("=")
        if not run:
            sys.exit(f"--run {spec!r}: expected LABEL=RUN")
        est = Estimator.from_checkpoint(run, device="cpu")
        est.max_depth = args.max_depth
        rows, poses_of = [], {}
        for name, rgb, depth, Kf in inputs:
            row = []
            for (mode, colour), column in zip(columns, labels, strict=True):
                seen = rgb if colour == "rgb" else np.full_like(rgb, 128)
                t0 = time.perf_counter()
                poses = est.predict(seen, depth, Kf, **MODES[mode])
                ms = 1000 * (time.perf_counter() - t0)
                img = draw_overlay(rgb, Kf, poses, est.model_points, show_scores=False,
                                   dim=0.75, label_scale=0.35)  # fmt: skip
                tag = mode if colour == "rgb" else f"{mode}_grey"
                save_image(args.out / f"{label}_{name}_{tag}.png", img)
                row.append(img)
                poses_of[f"{name}/{tag}"] = pose_dicts(poses)
                ids = sorted(int(p[0]) for p in poses)
                print(f"{label} {name} {column}: {len(poses)} poses {ids} ({ms:.0f} ms)")
            rows.append(row)
        save_image(args.out / f"{label}_sheet.png", sheet(rows, labels, [n for n, *_ in inputs]))
        record["runs"][label] = poses_of
    (args.out / "poses.json").write_text(json.dumps(record, indent=1))
    print(f"overlays and contact sheets in {args.out}")


if __name__ == "__main__":
    main()
