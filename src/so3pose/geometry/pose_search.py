"""Multi-start ICP: a model-based pose search around a first estimate, scored on the depth image.

Local ICP (:func:`so3pose.geometry.icp`) only corrects small errors: it converges to the nearest
local minimum. When the first estimate has the right position but a wrong rotation (what a
network that has learned segmentation and centres, but not yet rotations, produces), the right
pose is far from it. :func:`search_pose` therefore starts ICP from many rotations about the
estimated object centre and keeps the pose that best explains the depth image:

1. hypotheses: the first rotation ``R0`` and ``n_hypotheses - 1`` fixed pseudo-random rotations
   (seeded, the same for every call) about a centre estimated from the observed points (their
   mean, pushed away from the camera by about the object's radius), plus the first estimate
   itself;
2. a few coarse ICP iterations of all hypotheses at once on a few observed points (one grid
   lookup per iteration for all of them, :class:`NearestGrid`; pairs observed point -> nearest
   model point, as the default ICP direction; the pair distance shrinks from
   ``coarse_corr_dist`` to ``max_corr_dist``);
3. score of a pose = fraction of observed points within ``inlier_dist`` of the posed model minus
   ``free_space_weight`` x the *free-space violation*: the fraction of posed model points that
   project onto a valid depth pixel lying more than ``free_space_margin`` *behind* them (the
   camera sees through where the model would be). The second term tells the visible side of an
   object from its hidden side, which the point distances alone cannot;
4. a cascade: the ``mid_keep`` best get ``mid_iters`` ICP iterations on ``mid_points`` points
   and are re-scored; the ``keep`` best of those (and the first estimate) get ``fine_iters``
   iterations on all observed points, re-scored; the best pose wins and gets a last exact ICP
   (KD-tree pairs).

It uses the object model and the depth image, not the network: in results it must be reported as
its own refinement step (``--search``), next to the network's poses and plain ICP.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from so3pose.errors import So3poseError
from so3pose.geometry.checks import check_rotation_matrix, check_shape
from so3pose.geometry.fitting import fit_rigid
from so3pose.geometry.icp import icp
from so3pose.geometry.rotations import random_rotmat

__all__ = [
    "NearestGrid",
    "even_subset",
    "explained_points",
    "free_space_violation",
    "pose_score",
    "release_explained",
    "search_pose",
]


def even_subset(x: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` rows of ``x``, evenly strided (deterministic; all if ``len(x) <= n``).

    Example:
        >>> even_subset(np.arange(10), 4)
        array([0, 3, 6, 9])
    """
    if len(x) <= n:
        return x
    return x[np.linspace(0, len(x) - 1, n).round().astype(np.int64)]


def _hypothesis_rotations(n: int, seed: int) -> np.ndarray:
    """(n, 3, 3): identity first, then ``n - 1`` seeded uniform random rotations."""
    rots = np.empty((n, 3, 3))
    rots[0] = np.eye(3)
    if n > 1:
        rots[1:] = random_rotmat(n - 1, np.random.default_rng(seed))
    return rots


def free_space_violation(
    model_obj: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    margin: float = 0.015,
) -> np.ndarray:
    """Fraction of posed model points the depth image sees through.

    Args:
        model_obj: (P, 3) model points, object frame, metres.
        R: (H, 3, 3) rotations; t: (H, 3) translations (object to camera, metres).
        depth: (Hd, Wd) depth in metres (0 = missing); K: (3, 3) its intrinsics.
        margin: tolerance, metres (depth noise).

    Returns:
        (H,) fraction, over the posed model points that project inside the image onto a valid
        depth pixel, of those whose observed depth is more than ``margin`` larger than their z.
    """
    pts = np.matmul(model_obj[None], np.transpose(R, (0, 2, 1))) + t[:, None, :]  # (H, P, 3)
    z = pts[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(K[0, 0] * pts[..., 0] / z + K[0, 2]).astype(np.int64, copy=False)
        v = np.floor(K[1, 1] * pts[..., 1] / z + K[1, 2]).astype(np.int64, copy=False)
    Hd, Wd = depth.shape
    inside = (z > 0) & (u >= 0) & (u < Wd) & (v >= 0) & (v < Hd)
    d = np.where(inside, depth[np.clip(v, 0, Hd - 1), np.clip(u, 0, Wd - 1)], 0.0)
    valid = inside & (d > 0)
    behind = valid & (d > z + margin)
    return behind.sum(1) / np.maximum(valid.sum(1), 1)


def pose_score(
    tree: cKDTree,
    model_obj: np.ndarray,
    observed: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    depth: np.ndarray | None,
    K: np.ndarray | None,
    inlier_dist: float,
    free_space_margin: float,
    free_space_weight: float,
) -> np.ndarray:
    """(H,) scores of poses ``R (H, 3, 3), t (H, 3)`` (see the module docstring, step 3)."""
    q = np.matmul(observed[None] - t[:, None, :], R)  # observed in each object frame
    d, _ = tree.query(q.reshape(-1, 3), k=1, distance_upper_bound=inlier_dist)
    score = np.isfinite(d).reshape(len(R), -1).mean(1)
    if depth is not None and K is not None and free_space_weight > 0:
        score = score - free_space_weight * free_space_violation(
            model_obj, R, t, depth, K, free_space_margin
        )
    return score


class NearestGrid:
    """Approximate nearest model point by table lookup: a voxel grid around the model whose
    cells store the model point nearest to the cell centre (found once with a KD-tree).

    For a query q inside the grid the returned point is at most ``sqrt(3) * cell`` farther from
    q than the true nearest point (triangle inequality through the cell centre); queries
    outside the grid (more than ``margin`` from the model's bounding box) get none. The ICP
    iterations of :func:`search_pose` only need pairs, not exact nearest points, and a lookup
    costs a few numpy operations instead of a tree descent per point.

    Args:
        points: (P, 3) model points, object frame, metres.
        cell: cell size, metres.
        margin: extent of the grid beyond the bounding box, metres.
    """

    def __init__(self, points: np.ndarray, cell: float = 0.003, margin: float = 0.02) -> None:
        self.points = np.asarray(points, dtype=np.float64)
        self.cell = float(cell)
        self.lo = self.points.min(0) - margin
        self.shape = np.ceil((self.points.max(0) + margin - self.lo) / cell).astype(np.int64)
        cells = np.indices(tuple(self.shape)).reshape(3, -1).T
        _, idx = cKDTree(self.points).query(self.lo + (cells + 0.5) * cell, k=1)
        self.table = idx.astype(np.int32).reshape(tuple(self.shape))

    def query(self, q: np.ndarray, max_dist: float) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) queries -> distances (M,) (``inf``: none within ``max_dist`` or outside the
        grid) and indices (M,) of the paired model points."""
        c = np.floor((q - self.lo) / self.cell).astype(np.int64)
        inside = np.all((c >= 0) & (c < self.shape), axis=1)
        c = np.clip(c, 0, self.shape - 1)
        j = self.table[c[:, 0], c[:, 1], c[:, 2]].astype(np.int64)
        d = np.linalg.norm(q - self.points[j], axis=1)
        d[~inside | (d > max_dist)] = np.inf
        return d, j


_GRIDS: dict[tuple[bytes, float], NearestGrid] = {}
_MAX_GRIDS = 64


def _grid_for(model: np.ndarray, margin: float) -> NearestGrid:
    """The :class:`NearestGrid` of a model point set, built once per set (content-keyed)."""
    key = (hashlib.blake2b(np.ascontiguousarray(model).tobytes(), digest_size=16).digest(), margin)
    grid = _GRIDS.get(key)
    if grid is None:
        if len(_GRIDS) >= _MAX_GRIDS:
            _GRIDS.pop(next(iter(_GRIDS)))
        grid = _GRIDS[key] = NearestGrid(model, margin=margin)
    return grid


def _batched_icp(
    grid: NearestGrid,
    model: np.ndarray,
    obs: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    iters: int,
    max_corr_dist: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-point ICP of H poses at once (pairs: observed point -> nearest model point).

    ``R (H, 3, 3)``, ``t (H, 3)`` -> refined copies; a pose with fewer than 3 pairs within
    ``max_corr_dist`` keeps its last value. Same steps as :func:`so3pose.geometry.icp`, one
    grid lookup (:class:`NearestGrid`) and one batched SVD per iteration for all poses.
    """
    R, t = R.copy(), t.copy()
    n_obs = len(obs)
    for _ in range(iters):
        q = np.matmul(obs[None] - t[:, None, :], R)  # observed points in each object frame
        d, j = grid.query(q.reshape(-1, 3), max_corr_dist)
        w = np.isfinite(d).reshape(len(R), n_obs)
        ok = w.sum(1) >= 3
        if not ok.any():
            break
        src = model[j].reshape(len(R), n_obs, 3)[ok]
        R[ok], t[ok] = fit_rigid(src, np.broadcast_to(obs, src.shape), w[ok].astype(np.float64))
    return R, t


def search_pose(
    model_obj: Any,
    observed_cam: Any,
    R_init: Any,
    t_init: Any,
    depth: Any = None,
    K: Any = None,
    n_hypotheses: int = 1024,
    coarse_iters: int = 4,
    coarse_points: int = 30,
    keep: int = 4,
    max_corr_dist: float = 0.02,
    coarse_corr_dist: float = 0.05,
    centre_depth: float = 0.9,
    inlier_dist: float = 0.01,
    free_space_margin: float = 0.015,
    free_space_weight: float = 1.0,
    fine_iters: int = 15,
    mid_keep: int = 48,
    mid_iters: int = 4,
    mid_points: int = 100,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Best pose over ICP runs started from many rotations about the observed object's centre.

    Args:
        model_obj: (P, 3) model points, object frame, metres (a few hundred suffice).
        observed_cam: (M, 3) observed points of the object, camera frame, metres.
        R_init: (3, 3) first rotation; t_init: (3,) first translation (object to camera).
        depth: optional (Hd, Wd) depth image in metres (0 = missing) for the free-space term;
            K: its (3, 3) intrinsics. Without them the score is the inlier fraction alone.
        n_hypotheses: starting rotations (the first estimate's included). The defaults
            (1024 hypotheses on 30 points, 48 then 4 kept, centre depth 0.9) were chosen on
            80 demo training renders; the A/B numbers are in docs/experiments.md ("The
            model-based pose search").
        coarse_iters: ICP iterations of every hypothesis before they are ranked.
        coarse_points: observed points (evenly subsampled) used until the ranking; the
            ranking's free-space term uses ``4 * coarse_points`` model points.
        keep: hypotheses refined further (``fine_iters`` ICP iterations on all observed
            points, with the first estimate) after the ranking.
        max_corr_dist: ICP pair rejection distance, metres.
        coarse_corr_dist: pair rejection distance of the first coarse iteration (metres); it
            shrinks linearly to ``max_corr_dist`` over the coarse iterations, so that
            hypotheses whose centre is a few centimetres off still find their pairs.
        centre_depth: the hypotheses' object centre is the mean of the observed points moved
            away from the camera by ``centre_depth`` x the model's mean radius (mean distance
            of the model points to their centroid).
        inlier_dist: distance under which an observed point counts as explained, metres.
        free_space_margin, free_space_weight: the free-space term (module docstring).
        fine_iters: ICP iterations of the ``keep`` best (and of the exact last ICP).
        mid_keep: hypotheses kept after the coarse ranking for ``mid_iters`` ICP iterations
            on ``mid_points`` observed points and a second ranking (0: no middle stage).
        mid_iters, mid_points: see ``mid_keep``.
        seed: seed of the hypothesis rotations.

    Returns:
        R (3, 3), t (3,) float64 and the pose's score (higher is better, at most 1). With fewer
        than 3 observed points the first estimate is returned with score ``-inf``.
    """
    model = np.asarray(model_obj, dtype=np.float64)
    obs = np.asarray(observed_cam, dtype=np.float64)
    check_shape(model, "P 3", "model_obj")
    check_shape(obs, "M 3", "observed_cam")
    R0, t0 = np.asarray(R_init, dtype=np.float64), np.asarray(t_init, dtype=np.float64)
    check_rotation_matrix(R0, "R_init", atol=1e-4)
    check_shape(t0, "3", "t_init")
    if n_hypotheses < 1 or keep < 1:
        raise So3poseError(
            f"search_pose: n_hypotheses and keep must be >= 1, got {n_hypotheses} and {keep}"
        )
    dmap = None if depth is None else np.asarray(depth, dtype=np.float64)
    Kmat = None if K is None else np.asarray(K, dtype=np.float64)
    if len(obs) < 3 or len(model) < 3:
        return R0.copy(), t0.copy(), float("-inf")
    tree = cKDTree(model)
    widest = float(max(coarse_corr_dist, max_corr_dist))
    grid = _grid_for(model, widest)
    centroid = model.mean(0)
    # Hypotheses turn about a centre estimated from the observed points: the camera sees the
    # near side of the object, so its centre lies behind their mean, along the viewing ray.
    # (The network's centre was 2-5 cm off on the demo renders; see centre_depth.)
    mean_obs = obs.mean(0)
    radius = float(np.linalg.norm(model - centroid, axis=1).mean())
    c_cam = mean_obs + centre_depth * radius * mean_obs / max(np.linalg.norm(mean_obs), 1e-9)
    R = R0[None] @ _hypothesis_rotations(n_hypotheses, seed)
    t = c_cam[None] - R @ centroid
    few = even_subset(obs, coarse_points)
    for dist in np.linspace(widest, max_corr_dist, coarse_iters):
        R, t = _batched_icp(grid, model, few, R, t, 1, float(dist))
    args = (dmap, Kmat, inlier_dist, free_space_margin, free_space_weight)
    score = pose_score(tree, even_subset(model, 4 * coarse_points), few, R, t, *args)
    if 0 < mid_keep < len(R):  # middle stage: more points and iterations for the best few
        mid = np.argsort(-score, kind="stable")[:mid_keep]
        R, t = R[mid], t[mid]
        some = even_subset(obs, mid_points)
        R, t = _batched_icp(grid, model, some, R, t, mid_iters, max_corr_dist)
        score = pose_score(tree, even_subset(model, 4 * mid_points), some, R, t, *args)
    best = np.argsort(-score, kind="stable")[: min(keep, len(R))]
    R_c = np.concatenate([R0[None], R[best]])  # the first estimate competes too
    t_c = np.concatenate([t0[None], t[best]])
    R_c, t_c = _batched_icp(grid, model, obs, R_c, t_c, fine_iters, max_corr_dist)
    final = pose_score(tree, model, obs, R_c, t_c, *args)
    i = int(np.argmax(final))
    # The grid pairs are approximate (up to sqrt(3) x 3 mm): finish with exact ICP.
    R_best, t_best, _ = icp(model, obs, R_c[i], t_c[i], max_iters=fine_iters,
                            max_corr_dist=max_corr_dist)  # fmt: skip
    best_score = pose_score(tree, model, obs, R_best[None], t_best[None], *args)[0]
    if best_score < final[i]:  # exact ICP never made it worse in tests; keep the better one
        return R_c[i], t_c[i], float(final[i])
    return R_best, t_best, float(best_score)


def explained_points(
    model_obj: np.ndarray, R: np.ndarray, t: np.ndarray, points: np.ndarray, dist: float
) -> np.ndarray:
    """Which observed points the posed model explains: (M,) bool, True where a point lies within
    ``dist`` (metres) of a model point ``R @ m + t``.

    Args:
        model_obj: (P, 3) model points, object frame, metres; R (3, 3), t (3,) its pose.
        points: (M, 3) observed points, camera frame, metres.
    """
    pts = np.asarray(points, dtype=np.float64)
    out = np.zeros(len(pts), dtype=bool)
    if len(pts) == 0 or len(model_obj) == 0:
        return out
    posed = np.asarray(model_obj, dtype=np.float64) @ np.asarray(R).T + np.asarray(t)
    centre = posed.mean(0)
    radius = float(np.linalg.norm(posed - centre, axis=1).max())
    near = np.flatnonzero(np.linalg.norm(pts - centre, axis=1) <= radius + dist)
    if len(near):
        d, _ = cKDTree(posed).query(pts[near], k=1, distance_upper_bound=dist)
        out[near] = np.isfinite(d)
    return out


def release_explained(
    labelled: dict[int, np.ndarray], explained: dict[int, np.ndarray]
) -> dict[int, np.ndarray]:
    """Scene consistency of the segmented points of several posed objects.

    A point segmented as object ``k`` that another object's pose explains and ``k``'s own pose
    does not is most likely the other object's (a segmentation error at a contact): it is
    released from ``k``. Points no pose explains stay where the segmentation put them.

    Args:
        labelled: key -> (M,) bool, the points segmented as that object.
        explained: key -> (M,) bool, the points its pose explains (:func:`explained_points`);
            the same keys.

    Returns:
        key -> (M,) bool, ``labelled[k]`` without the released points.
    """
    out = {}
    for k, mine in labelled.items():
        others = np.zeros_like(mine)
        for k2, e in explained.items():
            if k2 != k:
                others |= e
        out[k] = mine & ~(others & ~explained[k])
    return out
