"""Point sampling at 640x480: uniform over the frame against off the support plane.

Renders a few 640x480 tabletop frames of the demo objects (``so3pose.data.synth``, 5 objects per
image, textured table plane, sensor noise) into a temporary folder and times
``sampling.sample_points`` with ``drop_plane`` off (the uniform draw of runs trained before the
option) and on (the default of new runs: RANSAC plane, distances of every valid pixel, even
draw), with the parts of the latter. Also prints the share of the points that fall on the
objects either way. Medians over ``--repeats`` runs, one thread.

    python benchmarks/bench_sampling.py [--repeats 30] [--points 1024]

(run from anywhere: it imports ``median_ms`` from ``bench_samples.py`` beside it)
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
from bench_samples import median_ms

from so3pose.data import sampling
from so3pose.data.bop_images import BopSplit
from so3pose.geometry import backproject_pixels
from so3pose.geometry.plane import fit_dominant_plane


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--images", type=int, default=3)
    args = ap.parse_args()
    from so3pose.data import synth

    with tempfile.TemporaryDirectory() as tmp:
        cfg = synth.SynthConfig(split="test", n_images=args.images, height=480, width=640,
                                objects_per_image=(5, 5), seed=0, noise=True)  # fmt: skip
        out = synth.synthesize("demo", Path(tmp) / "demo", cfg, progress=False)
        frames = list(BopSplit(out, "test"))
    n, N = len(frames), args.points
    share = {False: [], True: []}
    for f in frames:
        on_obj = np.zeros(f.depth.size, bool)
        for inst in f.instances:
            on_obj |= np.asarray(inst.mask_visib).reshape(-1)
        for drop in (False, True):
            s = sampling.sample_points(f.depth, f.K, N, np.random.default_rng(0), drop_plane=drop)
            share[drop].append(on_obj[s["pix_full"]].mean())
    f0 = frames[0]
    pix = np.flatnonzero(f0.depth > 0)
    rng = np.random.default_rng(0)
    print(f"{n} frames 640x480, {len(pix)} valid pixels in the first, {N} points")
    t_uni = median_ms(lambda r: sampling.sample_points(
        frames[r % n].depth, frames[r % n].K, N, rng), args.repeats)  # fmt: skip
    t_drop = median_ms(lambda r: sampling.sample_points(
        frames[r % n].depth, frames[r % n].K, N, rng, drop_plane=True), args.repeats)  # fmt: skip
    fit_pix = pix[rng.choice(len(pix), 2048, replace=False)]
    pts = backproject_pixels(f0.depth, f0.K, fit_pix)
    t_fit = median_ms(lambda r: fit_dominant_plane(pts, sampling.PLANE_THRESHOLD, rng),
                      args.repeats)  # fmt: skip
    plane = fit_dominant_plane(pts, sampling.PLANE_THRESHOLD, rng)
    t_dist = median_ms(lambda r: sampling.plane_distance_image(f0.depth, f0.K, plane),
                       args.repeats)  # fmt: skip
    kept = sampling.split_off_plane(f0.depth, f0.K, pix, rng)[0]
    t_even = median_ms(lambda r: sampling.choose_evenly(kept, 640, N, rng), args.repeats)
    print(f"  sample_points, uniform (drop_plane off)   {t_uni:7.2f} ms   points on objects "
          f"{100 * np.mean(share[False]):5.1f} %")  # fmt: skip
    print(f"  sample_points, off the plane (default)    {t_drop:7.2f} ms   points on objects "
          f"{100 * np.mean(share[True]):5.1f} %   ({t_drop / t_uni:.2f} x uniform)")  # fmt: skip
    print(f"    RANSAC plane on 2048 pixels             {t_fit:7.2f} ms")
    print(f"    distances of all valid pixels           {t_dist:7.2f} ms")
    print(f"    even draw of {len(kept)} off-plane pixels {t_even:7.2f} ms")


if __name__ == "__main__":
    main()
