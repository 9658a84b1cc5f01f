"""Pose error metrics: the ADD family (PoseCNN / PVN3D / FFB6D) and BOP 2019 MSSD / MSPD.

Conventions: poses map object to camera, ``x_cam = R @ x_obj + t``; ``R`` (3, 3), ``t`` (3,);
model points ``pts`` (N, 3) in the object frame. Distances are in the unit of ``pts`` and ``t``
(metres inside so3pose); MSPD is in pixels.

Definitions (DESIGN §5; BOP: Hodan et al., "BOP Challenge 2020 on 6D Object Localization",
ECCVW 2020, and bop_toolkit ``pose_error.py`` / ``misc.get_symmetry_transformations``):

- ADD   = mean_x || (R_e x + t_e) - (R_g x + t_g) ||.
- ADD-S = mean_{x1} min_{x2} || (R_g x1 + t_g) - (R_e x2 + t_e) ||: every ground-truth point
  takes its nearest estimated point (KD-tree of the posed estimate, never an N x N matrix).

Every metric poses the model points in the camera frame with the given ``R`` as it is: none
assumes an orthonormal ``R`` (real BOP ground truth is orthonormal to ~1e-4 only).
- ADD(-S) = ADD-S for symmetric objects, ADD otherwise.
- AUC (PoseCNN "VOCap"): accuracy-vs-threshold curve on [0, 0.1 m], normalised to 100.
- MSSD  = min_{S in syms} max_x || (R_e x + t_e) - (R_g (S_R x + S_t) + t_g) ||.
- MSPD  = min_{S in syms} max_x || proj(R_e x + t_e) - proj(R_g (S_R x + S_t) + t_g) ||, pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from so3pose.data.bop import ModelInfo

# Symmetry lower bounds are computed on _N_PROBE points, _SYM_CHUNK symmetries at a time.
_SYM_CHUNK = 256
_N_PROBE = 256


def transform_points(pts: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``R @ x + t`` for every row x of ``pts`` (N, 3) -> (N, 3)."""
    return np.asarray(pts, dtype=np.float64) @ np.asarray(R, dtype=np.float64).T + np.asarray(
        t, dtype=np.float64
    ).reshape(1, 3)


def add(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD: mean distance between corresponding model points under the two poses.

    Args:
        R_est, t_est: estimated pose, (3, 3) and (3,).
        R_gt, t_gt: ground-truth pose, (3, 3) and (3,).
        pts: (N, 3) model points, object frame.

    Returns:
        The mean distance, in the unit of ``pts`` / ``t`` (m).
    """
    d = transform_points(pts, R_est, t_est) - transform_points(pts, R_gt, t_gt)
    return float(np.linalg.norm(d, axis=1).mean())


@dataclass(frozen=True)
class EstimateTree:
    """The model points posed by an estimate, ``R_e x + t_e`` (m), in a KD-tree.

    The tree holds them in a frame aligned with the estimate, ``Q^T (R_e x + t_e - t_e)``, where
    ``Q`` is the orthonormal polar factor of ``R_e`` (``R_e = Q P``): a rigid change of frame,
    so distances are those of the camera frame (to rounding, ~1e-16 relative) for any ``R_e``,
    and the points lie close to the model's own axes, where a KD-tree (axis-aligned splits)
    is fastest (ADD-S about 1.2x faster than with a tree of the camera-frame points).

    Attributes:
        tree: ``cKDTree`` of the (N, 3) points in that frame.
        Q: (3, 3) orthonormal rotation of the frame; t: (3,) its origin (``t_e``), camera frame.
    """

    tree: cKDTree
    Q: np.ndarray
    t: np.ndarray

    def to_frame(self, pts_cam: np.ndarray) -> np.ndarray:
        """(M, 3) camera-frame points -> the tree's frame, ``Q^T (p - t)``."""
        return _to_frame(pts_cam, self.Q, self.t)


def _to_frame(pts_cam: np.ndarray, Q: np.ndarray, t: np.ndarray) -> np.ndarray:
    return (pts_cam - t.reshape(1, 3)) @ Q


def estimate_tree(R_est, t_est, pts) -> EstimateTree:
    """:class:`EstimateTree` of one estimate (build it once, reuse it as ``est_tree``).

    Pass it to :func:`adds` / :func:`add_s` when the estimate is compared with several
    ground-truth poses (as ``so3pose score`` does).

    Args:
        R_est, t_est: estimated pose, (3, 3) and (3,); ``R_est`` need not be orthonormal.
        pts: (N, 3) model points, object frame.
    """
    R = np.asarray(R_est, dtype=np.float64)
    t = np.asarray(t_est, dtype=np.float64).reshape(3).copy()
    U, _, Vt = np.linalg.svd(R)
    Q = U @ Vt
    return EstimateTree(cKDTree(_to_frame(transform_points(pts, R, t), Q, t)), Q, t)


def _check_est_tree(est_tree: EstimateTree, R_est, t_est, pts: np.ndarray) -> None:
    """A tree passed as ``est_tree`` must hold the N posed points (first one checked)."""
    tree = est_tree.tree
    ok = tree.n == len(pts) and tree.m == 3
    if ok and len(pts):
        first = est_tree.to_frame(transform_points(pts[:1], R_est, t_est))[0]
        ok = bool(np.allclose(tree.data[0], first, rtol=0.0, atol=1e-12))
    if not ok:
        raise ValueError(
            "est_tree is not a KD-tree of these model points under the estimated pose "
            "(build it with metrics.estimate_tree(R_est, t_est, pts))"
        )


def adds(R_est, t_est, R_gt, t_gt, pts, est_tree: EstimateTree | None = None) -> float:
    """ADD-S: mean over ground-truth points of the distance to the nearest estimated point.

    Both point sets are posed as given (camera frame) and the nearest estimated point of every
    ``R_g x + t_g`` is found in a KD-tree of the ``R_e x + t_e`` (:func:`estimate_tree`, after a
    rigid change of frame), so the result is the definition (equal to :func:`adds_naive` up to
    rounding) for any ``R_est``, also one that is orthonormal only to ~1e-4 like real BOP
    ground truth; the ground truth scored as an estimate gives exactly 0. (Querying a tree of
    the object-frame points with ``R_e^T (R_g x + t_g - t_e)`` would be exact only for an
    exactly orthonormal ``R_e``.)

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        pts: (N, 3) model points, object frame.
        est_tree: optional ``estimate_tree(R_est, t_est, pts)``, to reuse when one estimate is
            compared with several ground-truth poses; built here when None.

    Returns:
        The mean nearest-neighbour distance (m).

    Raises:
        ValueError: ``est_tree`` does not hold ``pts`` under the estimated pose.
    """
    pts = np.asarray(pts, dtype=np.float64)
    if est_tree is None:
        est_tree = estimate_tree(R_est, t_est, pts)
    else:
        _check_est_tree(est_tree, R_est, t_est, pts)
    query = est_tree.to_frame(transform_points(pts, R_gt, t_gt))
    dists, _ = est_tree.tree.query(query, k=1)
    return float(np.mean(dists))


def adds_naive(R_est, t_est, R_gt, t_gt, pts) -> float:
    """Brute-force reference of :func:`adds` (full N x N distance matrix, chunked)."""
    pts_est = transform_points(pts, R_est, t_est)
    pts_gt = transform_points(pts, R_gt, t_gt)
    mins = []
    for start in range(0, len(pts_gt), 1024):
        block = pts_gt[start : start + 1024]
        d2 = ((block[:, None, :] - pts_est[None, :, :]) ** 2).sum(-1)
        mins.append(np.sqrt(d2.min(axis=1)))
    return float(np.concatenate(mins).mean())


def add_s(R_est, t_est, R_gt, t_gt, pts, symmetric: bool, est_tree: cKDTree | None = None) -> float:
    """ADD(-S): :func:`adds` when ``symmetric`` else :func:`add` (m); ``est_tree`` as there."""
    if symmetric:
        return adds(R_est, t_est, R_gt, t_gt, pts, est_tree=est_tree)
    return add(R_est, t_est, R_gt, t_gt, pts)


def auc_vocap(errors, max_threshold: float = 0.1) -> float:
    """Area under the accuracy-vs-threshold curve on [0, max_threshold], in percent (PoseCNN VOCap).

    Errors above ``max_threshold`` (and inf / nan, e.g. a missing estimate) are failures. With
    the n errors sorted, d_1 <= ... <= d_m <= max_threshold the successful ones, the curve is k/n
    on (d_{k-1}, d_k] and m/n on (d_m, max_threshold]; its area is divided by max_threshold.

    Args:
        errors: (n,) errors (m), one per target instance.
        max_threshold: upper end of the threshold range (m).

    Returns:
        AUC in [0, 100]; 0 for an empty input.
    """
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    n = e.size
    if n == 0:
        return 0.0
    d = np.sort(e[np.isfinite(e) & (e <= max_threshold)])
    m = d.size
    if m == 0:
        return 0.0
    acc = np.arange(1, m + 1, dtype=np.float64) / n
    widths = np.diff(np.concatenate(([0.0], d)))
    area = float(np.sum(widths * acc) + (max_threshold - d[-1]) * acc[-1])
    return 100.0 * area / max_threshold


def accuracy_below(errors, thresholds) -> np.ndarray:
    """Percent of errors strictly below each threshold (inf / nan count as failures).

    Args:
        errors: (n,) errors.
        thresholds: scalar or (T,) thresholds, same unit as ``errors`` (per-instance
            thresholds such as 0.1 x diameter: compare ``errors < th`` in the caller).

    Returns:
        (T,) float64 percentages (a 0-d array for a scalar threshold).
    """
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    th = np.asarray(thresholds, dtype=np.float64)
    if e.size == 0:
        return np.zeros(th.shape)
    ok = np.isfinite(e)[None, :] & (e[None, :] < th.reshape(-1, 1))
    return (100.0 * ok.mean(axis=1)).reshape(th.shape)


def _rotation_about_axis(angle: float, axis: np.ndarray) -> np.ndarray:
    """Rodrigues' rotation by ``angle`` (rad) about the unit direction of ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    Kx = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.cos(angle) * np.eye(3) + np.sin(angle) * Kx + (1.0 - np.cos(angle)) * np.outer(a, a)


def symmetry_transforms(info: ModelInfo, max_sym_disc_step: float = 0.01) -> list[dict]:
    """Symmetry transformations of a model, as bop_toolkit's ``get_symmetry_transformations``.

    The set is {identity} + the discrete symmetries, each composed with every discretised
    continuous symmetry (when there are any). A continuous symmetry about ``axis`` through
    ``offset`` is sampled at angles i * 2 pi / n, i = 0..n-1, n = ceil(pi / max_sym_disc_step),
    so that the vertex furthest from the axis moves at most ``max_sym_disc_step`` x diameter
    between samples. Each element maps object points ``x -> R x + t``.

    Args:
        info: the model's metadata (translations in m).
        max_sym_disc_step: fraction of the diameter (BOP 2019: 0.01).

    Returns:
        list of dicts ``R`` (3, 3) and ``t`` (3,) (m).
    """
    disc = [(np.eye(3), np.zeros(3))]
    for T in info.symmetries_discrete:
        T = np.asarray(T, dtype=np.float64).reshape(4, 4)
        disc.append((T[:3, :3].copy(), T[:3, 3].copy()))
    cont = []
    for sym in info.symmetries_continuous:
        offset = np.asarray(sym["offset"], dtype=np.float64).reshape(3)
        steps = int(np.ceil(np.pi / max_sym_disc_step))
        step = 2.0 * np.pi / steps
        for i in range(steps):
            R = _rotation_about_axis(i * step, sym["axis"])
            cont.append((R, offset - R @ offset))
    out = []
    for R_d, t_d in disc:
        if not cont:
            out.append({"R": R_d, "t": t_d})
            continue
        for R_c, t_c in cont:
            out.append({"R": R_c @ R_d, "t": R_c @ t_d + t_c})
    return out


def _sym_arrays(syms: Sequence[dict] | None) -> tuple[np.ndarray, np.ndarray]:
    if not syms:
        return np.eye(3)[None], np.zeros((1, 3))
    Rs = np.stack([np.asarray(s["R"], dtype=np.float64).reshape(3, 3) for s in syms])
    ts = np.stack([np.asarray(s["t"], dtype=np.float64).reshape(3) for s in syms])
    return Rs, ts


def _gt_sym_linear(R_gt, t_gt, Rs, ts) -> tuple[np.ndarray, np.ndarray]:
    """(S, 3, 3) A and (S, 3) b with ``R_g (S_R x + S_t) + t_g = A x + b``."""
    R_gt = np.asarray(R_gt, dtype=np.float64)
    A = R_gt[None] @ Rs
    b = ts @ R_gt.T + np.asarray(t_gt, dtype=np.float64).reshape(1, 3)
    return A, b


def _min_over_syms(max_err, n_syms: int, n_pts: int) -> float:
    """``min_k max_err(k, all points)`` over symmetries k, exactly, with a lower-bound prune.

    ``max_err(ks, idx)`` returns, for each symmetry in ``ks``, the largest error over the points
    ``idx``. The largest error over a subset of the points is a lower bound of the largest over
    all of them, so symmetries are visited by increasing bound and the search stops once the
    bound reaches the best full value: the result is the exact minimum.
    """
    probe = np.unique(np.linspace(0, n_pts - 1, min(n_pts, _N_PROBE)).astype(np.int64))
    lower = np.concatenate(
        [
            max_err(np.arange(s, min(s + _SYM_CHUNK, n_syms)), probe)
            for s in range(0, n_syms, _SYM_CHUNK)
        ]
    )
    best = np.inf
    for k in np.argsort(lower, kind="stable"):
        if not lower[k] < best:
            break
        best = min(best, float(max_err(np.array([k]), slice(None))[0]))
    return best


def mssd(R_est, t_est, R_gt, t_gt, pts, syms) -> float:
    """Maximum Symmetry-aware Surface Distance (BOP 2019), in the unit of ``pts`` (m).

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        pts: (N, 3) model points (BOP: all vertices of the ``models_eval`` model).
        syms: output of :func:`symmetry_transforms` (an empty list means identity only).
    """
    pts = np.asarray(pts, dtype=np.float64)
    pts_est = transform_points(pts, R_est, t_est)
    A, b = _gt_sym_linear(R_gt, t_gt, *_sym_arrays(syms))

    def max_err(ks, idx):
        gt = pts[idx] @ A[ks].transpose(0, 2, 1) + b[ks][:, None, :]  # (S, P, 3)
        return np.sqrt(((gt - pts_est[idx][None]) ** 2).sum(-1)).max(axis=1)

    return _min_over_syms(max_err, len(A), len(pts))


def mssd_naive(R_est, t_est, R_gt, t_gt, pts, syms) -> float:
    """Reference MSSD: one transformed copy of the model per symmetry."""
    pts_est = transform_points(pts, R_est, t_est)
    Rs, ts = _sym_arrays(syms)
    errs = []
    for R_s, t_s in zip(Rs, ts, strict=True):
        pts_gt = transform_points(pts, np.asarray(R_gt) @ R_s, np.asarray(R_gt) @ t_s + t_gt)
        errs.append(np.linalg.norm(pts_est - pts_gt, axis=1).max())
    return float(min(errs))


def _project(pts_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    p = pts_cam @ np.asarray(K, dtype=np.float64).T
    return p[..., :2] / p[..., 2:3]


def mspd(R_est, t_est, R_gt, t_gt, pts, K, syms) -> float:
    """Maximum Symmetry-aware Projection Distance (BOP 2019), in pixels.

    Projections are ``(K x_cam)[:2] / (K x_cam)[2]`` (continuous image coordinates).

    Args:
        R_est, t_est, R_gt, t_gt: poses as in :func:`add`.
        pts: (N, 3) model points.
        K: (3, 3) camera intrinsics.
        syms: output of :func:`symmetry_transforms`.
    """
    pts = np.asarray(pts, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    proj_est = _project(transform_points(pts, R_est, t_est), K)
    A, b = _gt_sym_linear(R_gt, t_gt, *_sym_arrays(syms))

    def max_err(ks, idx):
        gt = pts[idx] @ A[ks].transpose(0, 2, 1) + b[ks][:, None, :]  # (S, P, 3)
        return np.sqrt(((_project(gt, K) - proj_est[idx][None]) ** 2).sum(-1)).max(axis=1)

    return _min_over_syms(max_err, len(A), len(pts))


def mspd_naive(R_est, t_est, R_gt, t_gt, pts, K, syms) -> float:
    """Reference MSPD: one projected copy of the model per symmetry."""
    proj_est = _project(transform_points(pts, R_est, t_est), K)
    Rs, ts = _sym_arrays(syms)
    errs = []
    for R_s, t_s in zip(Rs, ts, strict=True):
        pts_gt = transform_points(pts, np.asarray(R_gt) @ R_s, np.asarray(R_gt) @ t_s + t_gt)
        errs.append(np.linalg.norm(proj_est - _project(pts_gt, K), axis=1).max())
    return float(min(errs))
