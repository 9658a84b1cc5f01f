"""Benchmark: ADD-S over 1000 pose pairs on a ~2600-point model, KD-tree vs brute-force NumPy.

The model is a YCB-Video PoseCNN ``points.xyz`` (about 2620 points) from ``../shared/data`` when
present, else 2620 points sampled on a box surface. Timed:

- ``metrics.adds`` as called by users (KD-tree of the posed estimate built on every call);
- ``metrics.adds`` with that tree built once (``metrics.estimate_tree``) and reused, as
  ``so3pose score`` does when one estimate meets several ground-truth instances;
- two brute-force NumPy references on the full N x N distance matrix: ``metrics.adds_naive``
  (broadcast differences, chunked; the tests' reference) and the expanded form
  ``|a|^2 + |b|^2 - 2 a b^T`` (one BLAS product). They run on a sample of the pairs
  (``--brute-pairs``) and their time is scaled to all pairs; the output says so.

The references run on every (pairs / brute-pairs)-th pair, right after the KD-tree on the same
pair, so that both see the same machine load; the speed-up is the ratio of their per-pair
medians on those pairs. The ADD-S values of the methods are compared on the same pairs, and
once more with both rotations perturbed from orthonormal by 1e-4 (as real BOP ground truth).

Usage::

    python benchmarks/bench_metrics.py [--pairs 1000] [--brute-pairs 50]
"""

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from so3pose import metrics

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
YCBV_POINTS = SHARED / "ycbv_posecnn_points" / "models" / "002_master_chef_can" / "points.xyz"


def load_points() -> tuple[np.ndarray, str]:
    """(N, 3) model points in metres and a description of where they came from."""
    if YCBV_POINTS.is_file():
        pts = np.loadtxt(YCBV_POINTS, dtype=np.float64)[:, :3]
        return pts, f"{YCBV_POINTS.resolve()} ({len(pts)} points)"
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(2620, 3)) * np.array([0.05, 0.04, 0.08])
    axis = rng.integers(0, 3, size=len(pts))
    pts[np.arange(len(pts)), axis] = (
        np.sign(pts[np.arange(len(pts)), axis]) * np.array([0.05, 0.04, 0.08])[axis]
    )
    return pts, "box surface samples (shared data absent, 2620 points)"


def adds_brute_blas(R_e, t_e, R_g, t_g, pts) -> float:
    """Brute-force ADD-S, expanded form: ``|a|^2 + |b|^2 - 2 a b^T`` (one BLAS product)."""
    a = pts @ R_g.T + t_g  # ground-truth points
    b = pts @ R_e.T + t_e  # estimated points
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return float(np.sqrt(np.maximum(d2.min(axis=1), 0.0)).mean())


def _clock(fn, *args) -> tuple[float, float]:
    t0 = time.perf_counter()
    value = fn(*args)
    return time.perf_counter() - t0, value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=1000)
    ap.add_argument("--brute-pairs", type=int, default=50)
    args = ap.parse_args()

    pts, source = load_points()
    rng = np.random.default_rng(0)
    Rs = Rotation.random(2 * args.pairs, random_state=1).as_matrix()
    ts = rng.normal(scale=0.02, size=(2 * args.pairs, 3)) + np.array([0.0, 0.0, 0.8])
    pairs = [(Rs[2 * i], ts[2 * i], Rs[2 * i + 1], ts[2 * i + 1]) for i in range(args.pairs)]
    every = max(1, args.pairs // args.brute_pairs)

    t: dict[str, list[float]] = {"kd": [], "kd_reuse": [], "kd_s": [], "naive": [], "blas": []}
    diff = diff_p = 0.0
    for i, p in enumerate(pairs):
        dt, v = _clock(metrics.adds, *p, pts)
        t["kd"].append(dt)
        tree = metrics.estimate_tree(p[0], p[1], pts)
        t["kd_reuse"].append(_clock(metrics.adds, *p, pts, tree)[0])
        if i % every == 0:  # the references right after, under the same machine load
            t["kd_s"].append(dt)
            dt_n, v_n = _clock(metrics.adds_naive, *p, pts)
            dt_b, v_b = _clock(adds_brute_blas, *p, pts)
            t["naive"].append(dt_n)
            t["blas"].append(dt_b)
            diff = max(diff, abs(v - v_n), abs(v - v_b))
            R_e, R_g = (R + rng.uniform(-1e-4, 1e-4, size=(3, 3)) for R in (p[0], p[2]))
            q = (R_e, p[1], R_g, p[3], pts)
            diff_p = max(diff_p, abs(metrics.adds(*q) - metrics.adds_naive(*q)))
    med = {k: statistics.median(v) for k, v in t.items()}
    n, ns = len(pairs), len(t["naive"])
    print(f"model: {source}")
    print(f"ADD-S over {n} random pose pairs; per-pair medians, totals for {n} pairs")
    print(f"  KD-tree, built per call    : {med['kd'] * 1e3:8.2f} ms  total {sum(t['kd']):7.2f} s")
    print(
        f"  KD-tree, reused            : {med['kd_reuse'] * 1e3:8.2f} ms  "
        f"total {sum(t['kd_reuse']):7.2f} s"
    )
    for key, label in (("naive", "brute force, broadcasting"), ("blas", "brute force, BLAS form")):
        print(
            f"  {label:<27}: {med[key] * 1e3:8.2f} ms  total {med[key] * n:7.2f} s "
            f"(measured on {ns} of the pairs, scaled x{n / ns:g})"
        )
    for key, label in (("naive", "broadcasting"), ("blas", "BLAS form")):
        print(
            f"  speed-up of the KD-tree (built per call) vs {label:<12}: "
            f"{med[key] / med['kd_s']:6.1f} x  (medians on the same {ns} pairs)"
        )
    print(f"  max |KD-tree - brute force| on those pairs: {diff:.2e} m")
    print(f"  same, rotations perturbed from orthonormal by 1e-4: {diff_p:.2e} m")


if __name__ == "__main__":
    main()
