"""Near-symmetric objects: find the axis a model almost turns about, and sweep a pose about it.

A mug is a solid of revolution plus a handle: every turn of the cup about its axis fits the
cup's depth, and only the handle (a few per cent of the surface) tells them apart. ICP started a
few tens of degrees off leaves the handle's points unpaired (they lie farther than the pair
distance from the model's handle) and stays there. :func:`near_symmetry_axis` finds such an axis
from the model alone; :func:`sweep_about_axis` scores a pose turned about it in even steps,
refines the best few with ICP and keeps the best (the unturned pose competes).

All numpy, float64; object frame for models and axes, camera frame for observations, metres;
``x_cam = R @ x_obj + t``.
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from so3pose.geometry.pose_search import _batched_icp, _grid_for, even_subset, pose_score
from so3pose.geometry.icp import icp
from so3pose.geometry.rotations import rotmat_to_rotvec, rotvec_to_rotmat

__all__ = ["SymmetryAxis", "near_symmetry_axis", "sweep_about_axis"]

TEST_ANGLES = (np.pi / 3, 5 * np.pi / 6)
"""Turns (rad) under which a model must map onto itself to count as near-symmetric: neither is
a turn of a discrete symmetry of order 2, 3 or 4 about the same axis."""


class SymmetryAxis(NamedTuple):
    """An axis a model nearly turns about, object frame.

    Attributes:
        direction: (3,) unit vector; point: (3,) a point on the axis, metres.
        misfit: the ``quantile`` distance of the model turned about the axis to itself, over
            the same quantile of two disjoint samples of it unturned (1: as close as sampling).
    """

    direction: np.ndarray
    point: np.ndarray
    misfit: float


def _turned(points: np.ndarray, direction: np.ndarray, point: np.ndarray, angle: float):
    """(P, 3) points turned by ``angle`` about the axis through ``point`` along ``direction``."""
    turn = rotvec_to_rotmat(direction * angle)
    return (points - point) @ turn.T + point


def _self_fit(
    half_a: np.ndarray, half_b: np.ndarray, tree: cKDTree, direction: np.ndarray,
    point: np.ndarray, quantile: float, pair_dist: float,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Refine an axis by registering the model turned about it onto itself.

    For each of ``TEST_ANGLES``: ICP (pairs within ``pair_dist``) of ``half_b`` against
    ``half_a`` turned about the axis, started at that turn. On a near-symmetric model the turn's
    angle is free and its axis is pulled onto the symmetry axis; the axis is read back from the
    registered rigid motion (its rotation vector, and the least-squares point with
    ``(I - R) p = t``). Returns the mean direction, point and the largest ``quantile`` distance.
    """
    dirs, points, worst = [], [], 0.0
    for angle in TEST_ANGLES:
        turn = rotvec_to_rotmat(direction * angle)
        R, t, _ = icp(half_b, _turned(half_a, direction, point, angle), turn,
                      point - turn @ point, max_iters=30, max_corr_dist=pair_dist)  # fmt: skip
        rotvec = rotmat_to_rotvec(R)
        d = rotvec / max(float(np.linalg.norm(rotvec)), 1e-12)
        d = d if d @ direction >= 0 else -d
        p = np.linalg.lstsq(np.eye(3) - R, t, rcond=None)[0]
        dirs.append(d)
        points.append(p - (p - point) @ d * d)  # the axis point nearest the start point
        fitted = (_turned(half_a, direction, point, angle) - t) @ R  # back onto the model
        worst = max(worst, float(np.quantile(tree.query(fitted, k=1)[0], quantile)))
    d = np.mean(dirs, axis=0)
    return d / np.linalg.norm(d), np.mean(points, axis=0), worst


_AXES: dict[tuple[bytes, float, float], SymmetryAxis | None] = {}


def near_symmetry_axis(
    model: np.ndarray,
    quantile: float = 0.8,
    max_misfit: float = 1.5,
    n_points: int = 2000,
    pair_dist: float = 0.01,
) -> SymmetryAxis | None:
    """The axis that most nearly maps ``model`` onto itself when turned, if there is one.

    Each principal axis of the model points and each axis of the object frame (through the
    points' centroid) is refined by registering
    the model turned about it by each of ``TEST_ANGLES`` onto itself (ICP with pairs within
    ``pair_dist``, so that a part that breaks the symmetry, a mug's handle, is left unpaired),
    then judged: the ``quantile`` of the distances of one half of the points (every other one),
    turned about the refined axis, to their nearest point in the other half, over the same
    quantile unturned. A mug gives about 1; a box, a duck or an L-block many times that.

    Args:
        model: (P, 3) model surface points, object frame, metres (evenly spread; ``n_points``
            of them are used).
        quantile: the distance quantile compared (0.8: up to a fifth of the surface may break
            the symmetry).
        max_misfit: the largest ratio (turned over unturned) that counts as near-symmetric.
        pair_dist: ICP pair distance of the self-registration, metres.

    Returns:
        The axis with the smallest ratio when it is at most ``max_misfit``, else None. Cached
        per model point set.
    """
    pts = even_subset(np.asarray(model, dtype=np.float64), n_points)
    key = (hashlib.blake2b(pts.tobytes(), digest_size=16).digest(), quantile, max_misfit)
    if key in _AXES:
        return _AXES[key]
    half_a, half_b = pts[0::2], pts[1::2]
    tree = cKDTree(half_b)
    floor = max(float(np.quantile(tree.query(half_a, k=1)[0], quantile)), 1e-6)
    centroid = pts.mean(0)
    _, vecs = np.linalg.eigh(np.cov((pts - centroid).T))
    best: SymmetryAxis | None = None
    for direction in np.concatenate([vecs.T, np.eye(3)]):  # meshes are often modelled upright
        d, p = direction, centroid
        for _ in range(3):
            d, p, _worst = _self_fit(half_a, half_b, tree, d, p, quantile, pair_dist)
        turned = [tree.query(_turned(half_a, d, p, a), k=1)[0] for a in TEST_ANGLES]
        ratio = max(float(np.quantile(x, quantile)) for x in turned) / floor
        if best is None or ratio < best.misfit:
            best = SymmetryAxis(d, p, ratio)
    found = best if best is not None and best.misfit <= max_misfit else None
    _AXES[key] = found
    return found


def depth_support(
    model_obj: np.ndarray, R: np.ndarray, t: np.ndarray, depth: np.ndarray, K: np.ndarray,
    tol: float = 0.01,
) -> np.ndarray:
    """Fraction of posed model points that the depth image sees where they are.

    Args:
        model_obj: (P, 3) model points, object frame, metres.
        R: (H, 3, 3) rotations; t: (H, 3) translations (object to camera, metres).
        depth: (Hd, Wd) depth in metres (0 = missing); K: (3, 3) its intrinsics.
        tol: largest gap between a point's z and the depth of its pixel, metres.

    Returns:
        (H,) fraction of all ``P`` posed points that project onto a valid depth pixel within
        ``tol`` of their z (hidden points, on the far side, count as unsupported).
    """
    pts = np.matmul(model_obj[None], np.transpose(R, (0, 2, 1))) + t[:, None, :]  # (H, P, 3)
    z = pts[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(K[0, 0] * pts[..., 0] / z + K[0, 2])
        v = np.floor(K[1, 1] * pts[..., 1] / z + K[1, 2])
    Hd, Wd = depth.shape
    inside = (z > 0) & (u >= 0) & (u < Wd) & (v >= 0) & (v < Hd)
    ui = np.where(inside, u, 0).astype(np.int64)
    vi = np.where(inside, v, 0).astype(np.int64)
    d = np.where(inside, depth[vi, ui], 0.0)
    return ((d > 0) & (np.abs(d - z) <= tol)).mean(1)


def sweep_about_axis(
    model: np.ndarray,
    observed: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    axis: SymmetryAxis,
    depth: np.ndarray | None,
    K: np.ndarray | None,
    *,
    steps: int = 72,
    keep: int = 4,
    icp_iters: int = 10,
    max_corr_dist: float = 0.02,
    inlier_dist: float = 0.01,
    free_space_margin: float = 0.015,
    free_space_weight: float = 1.0,
    support_weight: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The best of a pose turned about ``axis`` in ``steps`` even steps, after ICP.

    Every turn is scored as the pose search scores (:func:`so3pose.geometry.pose_search.
    pose_score`: inliers within ``inlier_dist`` minus ``free_space_weight`` x the free-space
    violation); the ``keep`` best and the unturned pose get ``icp_iters`` iterations of ICP on
    all observed points and are scored again; the best wins.

    Args:
        model: (P, 3) model points, object frame, metres; observed: (M, 3) the object's observed
            points, camera frame, metres; R: (3, 3), t: (3,) the pose to turn.
        axis: from :func:`near_symmetry_axis`.
        depth, K: the depth image (metres, 0 = missing) and its intrinsics for the free-space
            term (None: inliers only).

    Returns:
        ``R (3, 3)``, ``t (3,)`` and the winner's score.
    """
    model = np.asarray(model, dtype=np.float64)
    obs = np.asarray(observed, dtype=np.float64)
    angles = 2 * np.pi * np.arange(steps) / steps
    turns = rotvec_to_rotmat(axis.direction[None] * angles[:, None])  # (S, 3, 3)
    Rs = R[None] @ turns
    # x_cam = R (turn (x - p) + p) + t  =>  t_k = t + R (p - turn p)
    ts = t[None] + (axis.point[None] - turns @ axis.point) @ R.T
    args = (depth, K, inlier_dist, free_space_margin, free_space_weight)
    tree = cKDTree(model)
    score_model = even_subset(model, 4 * min(len(obs), 150))

    def score_of(model_pts, obs_pts, Rh, th):
        s = pose_score(tree, model_pts, obs_pts, Rh, th, *args)
        if depth is not None and K is not None and support_weight > 0:
            s = s + support_weight * depth_support(model_pts, Rh, th, depth, K, inlier_dist)
        return s

    score = score_of(score_model, obs, Rs, ts)
    best = np.argsort(-score, kind="stable")[:keep]
    best = np.unique(np.concatenate([[0], best]))  # the unturned pose (angle 0) competes
    Rc, tc = _batched_icp(_grid_for(model, max_corr_dist), model, obs, Rs[best], ts[best],
                          icp_iters, max_corr_dist)  # fmt: skip
    final = score_of(model, obs, Rc, tc)
    i = int(np.argmax(final))
    return Rc[i], tc[i], float(final[i])
