"""Steps 4-6 of the pose pipeline (:mod:`so3pose.pose`): a voted pose refined on the observation.

4. ICP of the object's model points against its observed points (:func:`refine_pose`);
5. the model-based multi-start pose search (:func:`so3pose.geometry.pose_search.search_pose`),
   then ICP (:func:`refine_pose` with ``search``, :func:`search_then_icp`), on the depth pixels
   labelled as the object (:class:`LabelledDepth`) or on its segmented points;
6. scene consistency over the searched objects of one depth image
   (:func:`release_and_search_again`).

All numpy, float64; camera frame, metres, ``x_cam = R @ x_obj + t``.
"""

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from so3pose.geometry import icp as icp_refine
from so3pose.geometry.pose_search import (
    even_subset,
    explained_points,
    release_explained,
    search_pose,
)

SEARCH_OBSERVED = 150
"""Observed points per object given to the pose search (evenly subsampled)."""
SEARCH_MODEL = 500
"""Model points per object used by the search's coarse stage and score (evenly subsampled)."""
SCENE_EXPLAINED_DIST = 0.01
"""Step 6: a depth point is explained by a posed model within this distance (m); the search's
own inlier distance."""
SCENE_MIN_RELEASED = 0.03
"""Step 6: an object searches again when at least this fraction of its labelled depth pixels
was released (other objects' poses explain them, its own does not)."""


class LabelledDepth(NamedTuple):
    """A depth image whose valid pixels carry the labels of the nearest sampled points.

    Attributes:
        points: (M, 3) float64 back-projected valid depth pixels, camera frame, metres.
        labels: (M,) int64 class of the nearest sampled point within
            ``so3pose.pose.DENSE_LABEL_DIST`` (:func:`so3pose.pose.label_depth`), else 0.
        depth: (H, W) float64 depth, metres (0 = missing).
        K: (3, 3) float64 intrinsics of ``depth``.
    """

    points: np.ndarray
    labels: np.ndarray
    depth: np.ndarray
    K: np.ndarray


def labelled_pixels(labelled: LabelledDepth, c: int) -> np.ndarray:
    """(M,) bool: the finite depth points of ``labelled`` that carry the label ``c``."""
    return (labelled.labels == c) & np.isfinite(labelled.points).all(axis=1)


def refine_pose(
    model: np.ndarray,
    observed: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    *,
    search: bool,
    labelled: LabelledDepth | None,
    icp_max_iters: int,
    icp_max_corr_dist: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Step 4 (ICP) or, with ``search``, step 5 (the pose search, then ICP) for one object.

    Args:
        model: (P, 3) model points, object frame, metres; observed: (M, 3) camera frame, metres
            (:func:`observed_points`); R: (3, 3), t: (3,) the pose to start from.
        labelled: the search scores free space on its depth image (None: on the points only).
        icp_max_iters, icp_max_corr_dist: ICP settings (metres).

    Returns:
        The refined ``R (3, 3), t (3,)``, ``x_cam = R @ x_obj + t``.
    """
    if search:
        depth, K = (labelled.depth, labelled.K) if labelled is not None else (None, None)
        return search_then_icp(model, observed, R, t, depth, K, icp_max_iters, icp_max_corr_dist)
    R, t, _ = icp_refine(
        model, observed, R, t, max_iters=icp_max_iters, max_corr_dist=icp_max_corr_dist,
        direction="observed_to_model",
    )  # fmt: skip
    return R, t


def release_and_search_again(
    poses: list[tuple[np.ndarray, np.ndarray]],
    models: Mapping[int, np.ndarray],
    classes: list[int],
    labelled: LabelledDepth,
    *,
    icp_max_iters: int,
    icp_max_corr_dist: float,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Step 6: scene consistency of the searched objects of one depth image.

    A labelled depth pixel that another object's pose explains (within ``SCENE_EXPLAINED_DIST``)
    and its own does not is released from it (:func:`so3pose.geometry.pose_search.
    release_explained`); an object that loses at least ``SCENE_MIN_RELEASED`` of its pixels so
    (and keeps 3) is searched again from its pose, on the rest. Fewer than two objects: no-op.

    Args:
        poses: per class index, the searched ``(R (3, 3), t (3,))``.
        models: class index -> (P, 3) model points, object frame, metres (the searched objects).
        classes: the posed classes (index -> class); labelled: the labelled depth image.
        icp_max_iters, icp_max_corr_dist: ICP settings (metres).

    Returns:
        The poses, those searched again replaced.
    """
    searched = {i: labelled_pixels(labelled, classes[i]) for i in models}
    if len(searched) < 2:
        return poses
    cand = np.flatnonzero(np.logical_or.reduce(list(searched.values())))  # labelled pixels
    obs_cand = labelled.points[cand]
    mine = {i: m[cand] for i, m in searched.items()}
    explained = {
        i: explained_points(models[i], *poses[i], obs_cand, SCENE_EXPLAINED_DIST) for i in searched
    }
    poses = list(poses)
    for i, kept in release_explained(mine, explained).items():
        n_before = int(mine[i].sum())
        if n_before - int(kept.sum()) >= SCENE_MIN_RELEASED * n_before and kept.sum() >= 3:
            poses[i] = search_then_icp(
                models[i], obs_cand[kept], *poses[i], labelled.depth, labelled.K, icp_max_iters,
                icp_max_corr_dist,
            )  # fmt: skip
    return poses


def search_then_icp(
    mpts: np.ndarray,
    obs: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    dmap: np.ndarray | None,
    Kd: np.ndarray | None,
    icp_max_iters: int,
    icp_max_corr_dist: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Step 5 for one object: the pose search from ``R, t``, then ICP.

    Args:
        mpts: (P, 3) model points, object frame, metres; obs: (M, 3) observed points, camera
            frame, metres (``SEARCH_MODEL`` and ``SEARCH_OBSERVED`` of them, evenly subsampled,
            go to the search; twice as many observed points to the ICP).
        R: (3, 3), t: (3,) metres, the pose to start from.
        dmap: (H, W) depth, metres, and Kd: (3, 3) its intrinsics, for the search's free-space
            score (None: scored on the points only).
        icp_max_iters, icp_max_corr_dist: ICP settings (metres; the distance is also the
            search's inlier distance).

    Returns:
        ``R (3, 3), t (3,)``, ``x_cam = R @ x_obj + t``.
    """
    R, t, _ = search_pose(
        even_subset(mpts, SEARCH_MODEL), even_subset(obs, SEARCH_OBSERVED), R, t, dmap, Kd,
        max_corr_dist=icp_max_corr_dist,
    )  # fmt: skip
    R, t, _ = icp_refine(
        mpts, even_subset(obs, 2 * SEARCH_OBSERVED), R, t, max_iters=icp_max_iters,
        max_corr_dist=icp_max_corr_dist, direction="observed_to_model",
    )  # fmt: skip
    return R, t
