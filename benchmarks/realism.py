"""Depth statistics of real RGB-D frames beside those of rendered BOP splits.

Prints, for a folder of real depth images and for each rendered split, the statistics of
``so3pose.data.depth_stats``: the share of invalid pixels, the share of invalid pixels within
3 px of depth edges, the sensor noise on the table (median RMS of local plane fits) in depth
bands from 0.6 to 1.2 m, and the invalid share away from edges on the darkest and on the
brightest quarter of the pixels, with the relative difference of each render to the real
frames.

    python benchmarks/realism.py --real ../shared/data/ycbv_real_rgbd_nogt \\
        --real-K 1066.778,1067.487,312.9869,241.3109 --real-depth-factor 10000 \\
        --rendered <data>:test [<data2>:test ...]

Real frames: every ``*depth*.png`` in ``--real`` (uint16, ``--real-depth-factor`` units per
metre; the colour image of the same name with ``color`` for ``depth``, when there is one) or a
BOP split given as ``DATASET:SPLIT``. Rendered: BOP splits ``DATASET:SPLIT``.
"""

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from so3pose.data.depth_stats import DEPTH_BANDS, DepthStats, depth_stats
from so3pose.errors import So3poseError


def bop_frames(spec: str, max_frames: int) -> list[tuple]:
    """(depth metres, K, rgb) of the first ``max_frames`` images of a ``DATASET:SPLIT``."""
    from so3pose.data.bop_images import BopSplit

    dataset, _, split = spec.rpartition(":")
    if not dataset or not split:
        raise So3poseError(f"{spec!r}: expected DATASET:SPLIT, e.g. data/lmo:test")
    if not (Path(dataset) / split).is_dir():
        raise So3poseError(f"{spec}: split folder {Path(dataset) / split} not found")
    s = BopSplit(Path(dataset), split)
    return [(s[i].depth, s[i].K, s[i].rgb) for i in range(min(len(s), max_frames))]


def folder_frames(folder: str, K_text: str, factor: float) -> list[tuple]:
    try:
        fx, fy, cx, cy = (float(v) for v in K_text.split(","))
    except ValueError:
        raise So3poseError(f"--real-K {K_text!r}: expected fx,fy,cx,cy") from None
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    files = sorted(Path(folder).glob("*depth*.png"))
    if not files:
        raise So3poseError(f"--real {folder}: no *depth*.png files")
    frames = []
    for f in files:
        d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if d is None or d.ndim != 2:
            raise So3poseError(f"{f}: not a single-channel depth image")
        colour = f.with_name(f.name.replace("depth", "color"))
        rgb = cv2.imread(str(colour), cv2.IMREAD_COLOR) if colour.is_file() else None
        frames.append((d.astype(np.float64) / factor, K, None if rgb is None else rgb[..., ::-1]))
    return frames


def row(name: str, s: DepthStats, ref: DepthStats | None) -> str:
    """A table row: percentages and millimetres, each with its difference to ``ref``."""

    def rel(a: float, b: float | None) -> str:
        if b is None or not np.isfinite(a * b) or b == 0:
            return ""
        return f" ({a / b - 1:+.0%})"

    cells = [
        f"{100 * s.invalid_fraction:6.1f}{rel(s.invalid_fraction, ref and ref.invalid_fraction)}",
        f"{100 * s.invalid_near_edges:6.1f}"
        f"{rel(s.invalid_near_edges, ref and ref.invalid_near_edges)}",
    ]
    for band in DEPTH_BANDS:
        noise = s.plane_noise[band]
        cells.append(f"{1000 * noise:5.2f}{rel(noise, ref and ref.plane_noise[band])}")
    for name_ in ("invalid_dark", "invalid_bright"):
        v = getattr(s, name_)
        cells.append(f"{100 * v:6.1f}{rel(v, ref and getattr(ref, name_))}")
    return f"| {name} | " + " | ".join(cells) + " |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", required=True, help="folder of real *depth*.png, or DATASET:SPLIT")
    ap.add_argument(
        "--real-K",
        default="1066.778,1067.487,312.9869,241.3109",
        help="fx,fy,cx,cy of the real depth (default: YCB-Video camera 1)",
    )
    ap.add_argument(
        "--real-depth-factor",
        type=float,
        default=10000.0,
        help="depth png units per metre of the real frames (YCB-Video: 10000)",
    )
    ap.add_argument("--rendered", nargs="+", default=[], metavar="DATASET:SPLIT")
    ap.add_argument("--max-frames", type=int, default=50)
    args = ap.parse_args()
    try:
        if Path(args.real).is_dir():
            real = folder_frames(args.real, args.real_K, args.real_depth_factor)
        else:
            real = bop_frames(args.real, args.max_frames)
        ref = depth_stats(real)
        bands = " | ".join(f"plane noise {lo:g}-{hi:g} m (mm)" for lo, hi in DEPTH_BANDS)
        print(
            f"| frames | invalid (%) | invalid within 3 px of edges (%) | {bands} "
            "| invalid away from edges, darkest quarter (%) | brightest quarter (%) |"
        )
        print("|---|" + "---:|" * (4 + len(DEPTH_BANDS)))
        print(row(f"real: {Path(args.real).name} ({len(real)})", ref, None))
        for spec in args.rendered:
            frames = bop_frames(spec, args.max_frames)
            print(row(f"{spec.split('/')[-1]} ({len(frames)})", depth_stats(frames), ref))
        n = {b: ref.n_patches[b] for b in DEPTH_BANDS}
        print(f"real plane patches per band: {n}; (+x %): relative to the real frames")
    except So3poseError as e:
        sys.exit(f"realism.py: {e}")


if __name__ == "__main__":
    main()
