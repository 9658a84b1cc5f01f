"""Object poses from per-point outputs: segmentation -> mean-shift votes -> keypoint fit [-> ICP].

Pipeline of one frame (DESIGN §3, "Pose from votes"), :func:`poses_from_outputs`, for each class
``c`` present with at least ``min_points`` points (class 0 is background and never posed;
:func:`check_outputs` and :func:`group_by_class` come first); each step is a function of its own,
those of steps 4-6 in :mod:`so3pose.pose_refine`:

1. centre votes ``p - ctr_ofst`` of the class's points -> main mode (:func:`so3pose.voting.
   mean_shift`); the points whose centre vote lies within the inlier radius of that mode are the
   *inliers* of the object (the other points are treated as mis-segmented or as bad voters;
   :func:`vote_centres`);
2. keypoint votes ``p - kp_ofst[k]`` of the inliers -> one main mode per keypoint
   (:func:`vote_keypoints`);
3. ``R, t = fit_rigid(model keypoints, voted keypoints)`` over the K + 1 points (K keypoints,
   centre last), least squares (SVD, reflection-corrected), in float64
   (:func:`fit_keypoint_poses`; the score: :func:`pose_scores`);
4. optionally ICP of model points against all the points segmented as ``c``
   (:func:`~so3pose.pose_refine.refine_pose` on :func:`observed_points`);
5. optionally (``search=True``) the model-based multi-start ICP of
   :func:`so3pose.geometry.pose_search.search_pose` around the pose of step 3, on the depth
   pixels near the points segmented as ``c`` (each valid depth pixel takes the label of the
   nearest sampled point within ``DENSE_LABEL_DIST``: :func:`label_depth`), then ICP on them
   (:func:`~so3pose.pose_refine.refine_pose` with ``search``). It does not use the network
   beyond steps 1-3, so results must name it (``--search``);
6. with the search on a depth image and several objects, scene consistency: a depth pixel
   labelled as one object that another object's searched pose explains (within 1 cm) and its
   own does not is released from it (:func:`so3pose.geometry.pose_search.release_explained`;
   segmentation errors sit at the contacts between objects); an object that loses at least 3 %
   of its pixels so is searched again from its pose, on the rest. On 60 held-out demo renders
   this lifted the search from 85.5 to 86.8 % ADD(-S)-0.1d (docs/experiments.md;
   :func:`~so3pose.pose_refine.release_and_search_again`).

All classes and keypoints of a frame are voted in two batched mean-shift calls (centres, then
all keypoints of all classes); everything stays on the device of ``points`` until the final 3x3
pose is copied to numpy.

Confidence score (in [0, 1]): ``mean segmentation probability of the class's points x inlier
fraction`` (inliers of step 1 / points of the class). Ground-truth labels count as probability 1.

Oracle mode: :func:`oracle_outputs` builds labels and offsets from the ground-truth targets of a
batch; they go through the same :func:`poses_from_outputs` as network outputs, so a perfect
score checks the data, targets, voting and fitting, everything but the network.
"""

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from so3pose.errors import So3poseError
from so3pose.geometry import fit_rigid
from so3pose.pose_refine import (
    LabelledDepth,
    labelled_pixels,
    refine_pose,
    release_and_search_again,
)
from so3pose.voting import DEFAULT_BANDWIDTH, mean_shift

DEFAULT_MIN_POINTS = 3
"""Classes with fewer segmented points than this get no pose. Kept small on purpose: a missing
estimate always counts as a failure, while a pose from a few points may still be right (each
point votes for all K + 1 keypoints) and its score is low when its votes disagree; stray labels of
absent objects give extra low-score estimates, which the ADD and BOP protocols ignore."""


DENSE_LABEL_DIST = 0.04
"""A depth pixel takes the label of the nearest sampled point if it is this close (m). About
twice the spacing of the network's 1024 points over a 240x320 demo frame at 0.6-0.8 m (1.5-2 cm):
at 1.5 cm, a quarter of the object pixels stayed unlabelled, most at the object's borders and
thin parts (0.77 recall, 0.98 precision on 15 demo test frames; 4 cm: 0.95 and 0.98)."""


def nearest_labels(
    query: np.ndarray,
    points: np.ndarray,
    labels: np.ndarray,
    max_dist: float = DENSE_LABEL_DIST,
    tree: Any = None,
) -> np.ndarray:
    """The labelling rule of the dense pixels: each query point takes the class of its nearest
    sampled point within ``max_dist`` (0, background, when there is none).

    Args:
        query: (M, 3) back-projected pixels; points: (N, 3) finite sampled points, both camera
            frame, metres; labels: (N,) their classes; max_dist: metres; tree: a
            ``scipy.spatial.cKDTree(points)`` to reuse, or None.

    Returns:
        (M,) int64 classes.
    """
    from scipy.spatial import cKDTree

    lab = np.zeros(len(query), dtype=np.int64)
    if len(query) == 0 or len(points) == 0:
        return lab
    tree = tree if tree is not None else cKDTree(points)
    dist, nearest = tree.query(query, k=1, distance_upper_bound=max_dist)
    hit = np.isfinite(dist)
    lab[hit] = np.asarray(labels)[nearest[hit]]
    return lab


def dense_labels(
    points: np.ndarray,
    labels: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    max_dist: float = DENSE_LABEL_DIST,
    background: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Labels of every valid depth pixel by :func:`nearest_labels`.

    Args:
        points: (N, 3) sampled points, camera frame, metres; labels: (N,) their classes.
        depth: (H, W) depth, metres (0 = missing); K: (3, 3) its intrinsics.
        max_dist: farthest sampled point a pixel takes its label from, metres.
        background: (H, W) bool pixels labelled 0 whatever is near them (the plane the
            sampling left out: no sampled point there to take a label from), or None.

    Returns:
        ``(dense_points (M, 3), dense_labels (M,))``: the back-projected valid pixels and the
        class of the nearest sampled point within ``max_dist`` (0 otherwise).
    """
    from so3pose.geometry.camera import backproject_pixels

    pix = np.flatnonzero(np.isfinite(depth) & (depth > 0))
    dense = backproject_pixels(depth, K, pix)
    ok_pts = np.isfinite(points).all(1)
    lab = nearest_labels(dense, points[ok_pts], labels[ok_pts], max_dist)
    if background is not None:
        lab[np.asarray(background, bool).reshape(-1)[pix]] = 0
    return dense, lab


class PoseHypothesis(NamedTuple):
    """One estimated object pose, ``x_cam = R @ x_obj + t``; unpacks as (obj_id, R, t, score).

    Attributes:
        obj_id: BOP object id.
        R: (3, 3) float64 rotation, object to camera frame.
        t: (3,) float64 translation, camera frame, metres.
        score: confidence in [0, 1] (see the module docstring).
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    score: float


def keypoint_models(
    keypoints: Mapping[int, Mapping[str, Any]], obj_ids: list[int]
) -> tuple[dict[int, np.ndarray], dict[int, int]]:
    """Model keypoint sets per class from per-object keypoints.

    Args:
        keypoints: obj_id -> dict(kp=(K, 3), ctr=(3,)), object frame, metres (as
            ``so3pose.keypoints.load_or_compute_keypoints`` returns).
        obj_ids: the model's objects; class ``i + 1`` is ``obj_ids[i]``.

    Returns:
        kp_model: class -> (K + 1, 3) float64, the K keypoints then the centre (last);
        cls_to_obj: class -> obj_id.
    """
    kp_model, cls_to_obj = {}, {}
    for i, obj_id in enumerate(obj_ids):
        if obj_id not in keypoints:
            raise So3poseError(f"keypoints: no keypoints for object {obj_id}")
        entry = keypoints[obj_id]
        kp = np.asarray(entry["kp"], dtype=np.float64).reshape(-1, 3)
        ctr = np.asarray(entry["ctr"], dtype=np.float64).reshape(1, 3)
        kp_model[i + 1] = np.concatenate([kp, ctr], axis=0)
        cls_to_obj[i + 1] = int(obj_id)
    return kp_model, cls_to_obj


def labels_from_logits(seg_logits: Tensor) -> tuple[Tensor, Tensor]:
    """Predicted class and its softmax probability per point.

    Args:
        seg_logits: (..., n_cls + 1, N) segmentation logits (class 0 = background).

    Returns:
        labels: (..., N) int64 argmax class; probs: (..., N) its softmax probability.
    """
    probs, labels = torch.softmax(seg_logits.float(), dim=-2).max(dim=-2)
    return labels, probs


def _as_tensor(x: Any, name: str, dtype=None, device=None) -> Tensor:
    try:
        return torch.as_tensor(x, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError) as e:
        raise So3poseError(f"{name}: cannot convert to a tensor ({e})") from None


class VoteInputs(NamedTuple):
    """The per-point outputs of one frame, checked, as tensors on the device of ``points``.

    Attributes:
        points: (N, 3) float32 or float64, camera frame, metres.
        labels: (N,) int64 class per point (0 background).
        kp_ofst: (K, N, 3) keypoint offsets ``p - kp``, dtype of ``points``, metres.
        ctr_ofst: (1, N, 3) centre offsets ``p - ctr``, dtype of ``points``, metres.
        classes: the classes to pose (> 0, in both ``kp_model`` and ``cls_to_obj``), increasing.
    """

    points: Tensor
    labels: Tensor
    kp_ofst: Tensor
    ctr_ofst: Tensor
    classes: list[int]


def check_outputs(
    points: Any,
    labels: Any,
    kp_ofst: Any,
    ctr_ofst: Any,
    kp_model: Mapping[int, Any],
    cls_to_obj: Mapping[int, int],
) -> VoteInputs:
    """Step 0: convert and check the arguments of :func:`poses_from_outputs` (same meanings).

    Integer points are taken as float64, half precision (mixed-precision outputs) as float32;
    the offsets follow the points' dtype and device, the labels become int64.

    Raises:
        So3poseError: a shape that does not match ``points (N, 3)``, or a ``kp_model`` entry of
            a posed class that is not ``(K + 1, 3)``.
    """
    pts = _as_tensor(points, "points")
    if not pts.is_floating_point():
        pts = pts.double()
    elif pts.dtype not in (torch.float32, torch.float64):
        pts = pts.float()  # half / bfloat16 (mixed precision): vote in float32
    dev, dt = pts.device, pts.dtype
    lab = _as_tensor(labels, "labels", device=dev).long()
    kpo = _as_tensor(kp_ofst, "kp_ofst", dtype=dt, device=dev)
    cto = _as_tensor(ctr_ofst, "ctr_ofst", dtype=dt, device=dev)
    n = pts.shape[0] if pts.dim() == 2 else -1
    if pts.dim() != 2 or pts.shape[1] != 3:
        raise So3poseError(f"points: expected (N, 3), got {tuple(pts.shape)}")
    if lab.shape != (n,):
        raise So3poseError(f"labels: expected ({n},), got {tuple(lab.shape)}")
    if kpo.dim() != 3 or kpo.shape[1:] != (n, 3):
        raise So3poseError(f"kp_ofst: expected (K, {n}, 3), got {tuple(kpo.shape)}")
    if cto.shape != (1, n, 3):
        raise So3poseError(f"ctr_ofst: expected (1, {n}, 3), got {tuple(cto.shape)}")
    n_kp = kpo.shape[0]
    classes = sorted(c for c in kp_model if c in cls_to_obj and c > 0)
    for c in classes:
        if np.shape(kp_model[c]) != (n_kp + 1, 3):
            raise So3poseError(
                f"kp_model[{c}]: expected ({n_kp + 1}, 3) (K keypoints + centre), "
                f"got {np.shape(kp_model[c])}"
            )
    return VoteInputs(pts, lab, kpo, cto, classes)


class ClassPoints(NamedTuple):
    """The points of each posed class, as padded index rows.

    Attributes:
        classes: the C classes with at least ``min_points`` points, increasing.
        idx: (C, Nmax) int64 point indices of each class, in increasing order, 0-padded.
        mask: (C, Nmax) bool, True on the valid slots of ``idx``.
    """

    classes: list[int]
    idx: Tensor
    mask: Tensor


def group_by_class(labels: Tensor, classes: list[int], min_points: int) -> ClassPoints:
    """The points of each class of ``classes`` that has at least ``min_points`` of them.

    Args:
        labels: (N,) int64 class per point; classes: candidate classes (non-empty).
        min_points: classes with fewer points are left out (at least 1 point in any case).

    Returns:
        :class:`ClassPoints`; empty tensors (0, 0) when no class qualifies.
    """
    dev = labels.device
    top = max(max(classes), int(labels.max())) if labels.numel() else max(classes)
    counts = torch.bincount(labels.clamp_min(0), minlength=top + 1)
    cand = torch.tensor(classes, dtype=torch.int64, device=dev)
    ok = counts[cand] >= max(1, min_points)
    sel_t = cand[ok]
    sel = sel_t.tolist()
    if not sel:
        empty = torch.zeros(0, 0, dtype=torch.int64, device=dev)
        return ClassPoints(sel, empty, empty.bool())
    slot_of = torch.full((top + 1,), -1, dtype=torch.int64, device=dev)
    slot_of[sel_t] = torch.arange(len(sel), device=dev)
    slot = slot_of[labels.clamp_min(0)]
    pt_idx = torch.nonzero(slot >= 0).squeeze(1)
    slot = slot[pt_idx]
    order = torch.argsort(slot, stable=True)
    pt_idx, slot = pt_idx[order], slot[order]
    n_per = counts[sel_t]
    starts = torch.cumsum(n_per, 0) - n_per
    pos = torch.arange(len(slot), device=dev) - starts[slot]
    n_max = int(n_per.max())
    idx = torch.zeros(len(sel), n_max, dtype=torch.int64, device=dev)
    mask = torch.zeros(len(sel), n_max, dtype=torch.bool, device=dev)
    idx[slot, pos] = pt_idx
    mask[slot, pos] = True
    return ClassPoints(sel, idx, mask)


class CentreVotes(NamedTuple):
    """Step 1's result for C classes.

    Attributes:
        mode: (C, 3) main mode of each class's centre votes, camera frame, metres.
        inliers: (C, Nmax) bool over the slots of :class:`ClassPoints`: the points whose centre
            vote lies within the inlier radius of the mode (all the class's points when none do).
        n_inliers: (C,) int64 number of inliers before that fallback (0 when none).
        finite: (C,) bool, the class has at least one finite centre vote.
    """

    mode: Tensor
    inliers: Tensor
    n_inliers: Tensor
    finite: Tensor


def vote_centres(
    points: Tensor,
    ctr_ofst: Tensor,
    groups: ClassPoints,
    bandwidth: float,
    *,
    tol: float,
    n_seeds: int,
    inlier_radius: float | None,
) -> CentreVotes:
    """Step 1: the centre votes ``p - ctr_ofst`` of every class, voted in one mean-shift call.

    Args:
        points: (N, 3) camera frame, metres; ctr_ofst: (1, N, 3) centre offsets, metres.
        groups: the classes' points (:func:`group_by_class`).
        bandwidth, tol, inlier_radius: metres (:func:`so3pose.voting.mean_shift`; the inlier
            radius defaults to the bandwidth); n_seeds: mean-shift seeds per class.
    """
    votes = (points - ctr_ofst[0])[groups.idx]  # (C, Nmax, 3)
    mode, inl = mean_shift(
        votes, bandwidth, mask=groups.mask, tol=tol, n_seeds=n_seeds, inlier_radius=inlier_radius
    )
    n_in = inl.sum(1)
    inl = torch.where((n_in > 0)[:, None], inl, groups.mask)  # no inlier at all: keep every point
    finite = (groups.mask & torch.isfinite(votes).all(-1)).any(1)
    return CentreVotes(mode, inl, n_in, finite)


def vote_keypoints(
    points: Tensor,
    kp_ofst: Tensor,
    groups: ClassPoints,
    inliers: Tensor,
    bandwidth: float,
    *,
    tol: float,
    n_seeds: int,
) -> tuple[Tensor, Tensor]:
    """Step 2: the keypoint votes ``p - kp_ofst[k]`` of each class's centre inliers, all
    classes x keypoints in one mean-shift call.

    Args:
        points: (N, 3) camera frame, metres; kp_ofst: (K, N, 3) keypoint offsets, metres.
        groups: the classes' points; inliers: (C, Nmax) bool (:attr:`CentreVotes.inliers`).
        bandwidth, tol: metres; n_seeds: mean-shift seeds per vote set.

    Returns:
        modes: (C, K, 3) the main mode per class and keypoint, camera frame, metres;
        finite: (C, K) bool, the vote set has at least one finite inlier vote.
    """
    n_cls, n_max = groups.idx.shape
    n_kp = kp_ofst.shape[0]
    votes = (points[None] - kp_ofst)[:, groups.idx]  # (K, C, Nmax, 3)
    votes = votes.transpose(0, 1).reshape(n_cls * n_kp, n_max, 3)
    mask = inliers[:, None, :].expand(n_cls, n_kp, n_max).reshape(n_cls * n_kp, n_max)
    modes, _ = mean_shift(votes, bandwidth, mask=mask, tol=tol, n_seeds=n_seeds)
    finite = (mask & torch.isfinite(votes).all(-1)).any(1).reshape(n_cls, n_kp)
    return modes.reshape(n_cls, n_kp, 3), finite


def fit_keypoint_poses(
    kp_model: Mapping[int, Any],
    classes: list[int],
    kp_modes: Tensor,
    kp_finite: Tensor,
    centres: CentreVotes,
) -> tuple[Tensor, Tensor]:
    """Step 3: ``R, t`` per class by the least-squares fit of the model keypoints and centre to
    the voted ones (:func:`so3pose.geometry.fit_rigid`, float64).

    A vote set without any finite vote (diverged outputs) has a meaningless mode and is left out
    of its fit (weight 0).

    Args:
        kp_model: class -> (K + 1, 3) model keypoints, centre last, object frame, metres.
        classes: the C posed classes; kp_modes: (C, K, 3) and kp_finite: (C, K) from
            :func:`vote_keypoints`; centres: step 1's :class:`CentreVotes`.

    Returns:
        R: (C, 3, 3) float64, object to camera frame; t: (C, 3) float64, camera frame, metres.
    """
    model = torch.as_tensor(
        np.stack([np.asarray(kp_model[c], dtype=np.float64) for c in classes]),
        device=kp_modes.device,
    )
    voted = torch.cat([kp_modes, centres.mode[:, None]], dim=1)  # (C, K + 1, 3)
    ok = torch.cat([kp_finite, centres.finite[:, None]], dim=1)
    weights = None if bool(ok.all()) else ok.double()
    return fit_rigid(model, voted.double(), weights)


def pose_scores(groups: ClassPoints, n_inliers: Tensor, seg_probs: Any, n: int) -> Tensor:
    """Confidence per class: mean label probability of its points x its centre-inlier fraction.

    Args:
        groups: the classes' points; n_inliers: (C,) step 1's inlier counts.
        seg_probs: (N,) probability of each point's label, or None (probability 1, as for
            ground-truth labels); n: the number of points N.

    Returns:
        (C,) float64 scores in [0, 1].

    Raises:
        So3poseError: ``seg_probs`` not of shape (N,).
    """
    n_pts = groups.mask.sum(1).to(torch.float64)
    if seg_probs is None:
        mean_prob = torch.ones_like(n_pts)
    else:
        pr = _as_tensor(seg_probs, "seg_probs", dtype=torch.float64, device=groups.idx.device)
        if pr.shape != (n,):
            raise So3poseError(f"seg_probs: expected ({n},), got {tuple(pr.shape)}")
        mean_prob = (pr[groups.idx] * groups.mask).sum(1) / n_pts
    return mean_prob * n_inliers.to(torch.float64) / n_pts


def label_depth(
    points: Tensor, labels: Tensor, depth: Any, K_depth: Any, plane_mask: Any = None
) -> LabelledDepth:
    """Step 5's observations: the depth pixels, labelled from the sampled points.

    The labels are those of :func:`dense_labels` (nearest sampled point within
    ``DENSE_LABEL_DIST``; the pixels of ``plane_mask`` background).

    Args:
        points: (N, 3) sampled points, camera frame, metres; labels: (N,) their classes.
        depth: (H, W) depth, metres (0 = missing); K_depth: (3, 3) its intrinsics.
        plane_mask: (H, W) bool, the plane's pixels the sampling left out, or None.
    """
    dmap = np.asarray(_as_tensor(depth, "depth").detach().cpu().double().numpy())
    Kd = np.asarray(_as_tensor(K_depth, "K_depth").detach().cpu().double().numpy())
    bg = None if plane_mask is None else np.asarray(_as_tensor(plane_mask, "plane_mask").cpu())
    dense, lab = dense_labels(
        points.detach().cpu().double().numpy(), labels.cpu().numpy(), dmap, Kd, background=bg
    )
    return LabelledDepth(dense, lab, dmap, Kd)


def observed_points(
    points: Tensor, groups: ClassPoints, i: int, labelled: LabelledDepth | None
) -> np.ndarray:
    """The observation of class ``groups.classes[i]`` that ICP or the search aligns the model to.

    Args:
        points: (N, 3) sampled points, camera frame, metres; groups: the classes' points.
        labelled: the labelled depth image (search on a depth image), or None.

    Returns:
        (M, 3) float64, camera frame, metres, all finite: the class's labelled depth pixels, or
        (``labelled`` None) its segmented sampled points.
    """
    if labelled is not None:
        return labelled.points[labelled_pixels(labelled, groups.classes[i])]
    obs = points[groups.idx[i][groups.mask[i]]].detach().cpu().double().numpy()
    return obs[np.isfinite(obs).all(axis=1)]


def poses_from_outputs(
    points: Any,
    labels: Any,
    kp_ofst: Any,
    ctr_ofst: Any,
    kp_model: Mapping[int, Any],
    cls_to_obj: Mapping[int, int],
    icp: bool = False,
    *,
    seg_probs: Any = None,
    model_points: Mapping[int, Any] | None = None,
    bandwidth: float = DEFAULT_BANDWIDTH,
    min_points: int = DEFAULT_MIN_POINTS,
    n_seeds: int = 32,
    inlier_radius: float | None = None,
    tol: float = 1e-5,
    icp_max_iters: int = 30,
    icp_max_corr_dist: float = 0.02,
    search: bool = False,
    depth: Any = None,
    K_depth: Any = None,
    scene_consistency: bool = True,
    plane_mask: Any = None,
) -> list[PoseHypothesis]:
    """Object poses of one frame from per-point labels and offsets.

    The steps of the module docstring: :func:`check_outputs`, :func:`group_by_class`, then
    :func:`vote_centres` (1), :func:`vote_keypoints` (2), :func:`fit_keypoint_poses` (3) and
    :func:`pose_scores`; :func:`label_depth`, :func:`observed_points`, then
    :func:`~so3pose.pose_refine.refine_pose` (4 or 5) and
    :func:`~so3pose.pose_refine.release_and_search_again` (6).

    Args:
        points: (N, 3) observed points, camera frame, metres (not centred).
        labels: (N,) int class per point (0 background), e.g. from :func:`labels_from_logits`.
        kp_ofst: (K, N, 3) keypoint offsets ``p - kp`` (camera frame, metres).
        ctr_ofst: (1, N, 3) centre offsets ``p - ctr``.
        kp_model: class -> (K + 1, 3) model keypoints, object frame, metres, centre last.
        cls_to_obj: class -> BOP obj_id; only classes in both mappings are posed.
        icp: refine each pose by ICP of ``model_points[obj_id]`` against the class's points.
        seg_probs: (N,) probability of each point's label (None: 1, as for ground truth).
        model_points: obj_id -> (M, 3) model points (object frame, metres; a subsample of the
            mesh vertices) for ICP; objects without an entry are not refined.
        bandwidth: mean-shift bandwidth, metres.
        min_points: classes with fewer points get no pose.
        n_seeds: mean-shift seeds per vote set.
        inlier_radius: radius of the centre-vote inliers, metres (default: the bandwidth).
        tol: mean-shift convergence threshold, metres.
        icp_max_iters, icp_max_corr_dist: ICP settings (metres).
        search: refine by the model-based pose search (step 5), then ICP; needs
            ``model_points``. With ``depth`` (H, W) metres and its ``K_depth`` (3, 3) the search
            runs on the labelled depth pixels and scores free space; without, on the points.
        scene_consistency: with the search on a depth image, step 6 (release the pixels
            other objects' poses explain, search again); False: step 5 alone.
        plane_mask: (H, W) bool pixels of ``depth`` on the plane the sampling left out
            (background for the search's labels), or None.

    Returns:
        One :class:`PoseHypothesis` per posed class, in increasing class order. The voting runs
        in the dtype of ``points`` (float64 gives exact poses from exact votes; integer points
        are taken as float64, half precision as float32), the fit in float64.
    """
    inp = check_outputs(points, labels, kp_ofst, ctr_ofst, kp_model, cls_to_obj)
    if not inp.classes or len(inp.points) == 0:
        return []
    groups = group_by_class(inp.labels, inp.classes, min_points)
    if not groups.classes:
        return []
    pts = inp.points
    centres = vote_centres(pts, inp.ctr_ofst, groups, bandwidth, tol=tol, n_seeds=n_seeds,
                           inlier_radius=inlier_radius)  # fmt: skip
    kp_modes, kp_finite = vote_keypoints(pts, inp.kp_ofst, groups, centres.inliers, bandwidth,
                                         tol=tol, n_seeds=n_seeds)  # fmt: skip
    R, t = fit_keypoint_poses(kp_model, groups.classes, kp_modes, kp_finite, centres)
    score = pose_scores(groups, centres.n_inliers, seg_probs, len(pts)).cpu().numpy()
    poses = list(zip(R.cpu().numpy(), t.cpu().numpy(), strict=True))
    objs = [int(cls_to_obj[c]) for c in groups.classes]
    models = {}  # class index -> (P, 3) model points of the objects refined (steps 4-6)
    if (icp or search) and model_points is not None:
        models = {i: np.asarray(model_points[o], np.float64) for i, o in enumerate(objs)
                  if o in model_points}  # fmt: skip
    labelled = None
    if search and depth is not None and K_depth is not None:
        labelled = label_depth(pts, inp.labels, depth, K_depth, plane_mask)
    for i, model in models.items():
        poses[i] = refine_pose(model, observed_points(pts, groups, i, labelled), *poses[i],
                               search=search, labelled=labelled, icp_max_iters=icp_max_iters,
                               icp_max_corr_dist=icp_max_corr_dist)  # fmt: skip
    if scene_consistency and labelled is not None:
        poses = release_and_search_again(poses, models, groups.classes, labelled,
                                         icp_max_iters=icp_max_iters,
                                         icp_max_corr_dist=icp_max_corr_dist)  # fmt: skip
    return [
        PoseHypothesis(o, np.array(R_i), np.array(t_i), float(s))
        for o, (R_i, t_i), s in zip(objs, poses, score, strict=True)
    ]


def batch_item(batch: Mapping[str, Any], b: int) -> dict[str, Any]:
    """Sample ``b`` of a Batch dict (tensors and lists indexed along their first dim)."""
    return {
        k: (v[b] if isinstance(v, (Tensor, list, tuple, np.ndarray)) else v)
        for k, v in batch.items()
    }


def oracle_outputs(batch_item: Mapping[str, Any]) -> dict[str, Any]:
    """Ground-truth 'outputs' of one sample, for :func:`poses_from_outputs`.

    Args:
        batch_item: one sample of a Batch dict (see :func:`batch_item`) with ``points (N, 3)``,
            ``labels (N,)``, ``kp_ofst (K, N, 3)`` and ``ctr_ofst (1, N, 3)`` targets.

    Returns:
        dict(points, labels, kp_ofst, ctr_ofst, seg_probs=None): keyword arguments of
        :func:`poses_from_outputs` (the GT labels count as probability 1).
    """
    missing = [k for k in ("points", "labels", "kp_ofst", "ctr_ofst") if k not in batch_item]
    if missing:
        raise So3poseError(f"oracle mode needs the targets {missing} in the batch")
    return {
        "points": batch_item["points"],
        "labels": batch_item["labels"],
        "kp_ofst": batch_item["kp_ofst"],
        "ctr_ofst": batch_item["ctr_ofst"],
        "seg_probs": None,
    }


def network_outputs(points: Tensor, outputs_item: Mapping[str, Tensor]) -> dict[str, Any]:
    """Network outputs of one sample as keyword arguments of :func:`poses_from_outputs`.

    Args:
        points: (N, 3) the sample's points, camera frame, metres.
        outputs_item: one sample of ``PoseNet.forward``: ``seg_logits (n_cls + 1, N)``,
            ``kp_ofst (K, N, 3)``, ``ctr_ofst (1, N, 3)``.
    """
    labels, probs = labels_from_logits(outputs_item["seg_logits"])
    return {
        "points": points,
        "labels": labels,
        "kp_ofst": outputs_item["kp_ofst"],
        "ctr_ofst": outputs_item["ctr_ofst"],
        "seg_probs": probs,
    }


def poses_for_batch(
    batch: Mapping[str, Any],
    outputs: Mapping[str, Tensor] | None,
    kp_model: Mapping[int, Any],
    cls_to_obj: Mapping[int, int],
    oracle: bool = False,
    **kwargs: Any,
) -> list[list[PoseHypothesis]]:
    """Poses of every sample of a batch, from network ``outputs`` or (``oracle``) the targets.

    Args:
        batch: Batch dict (``points (B, N, 3)``; with ``oracle`` also the targets).
        outputs: ``PoseNet.forward`` dict (ignored with ``oracle``).
        kp_model, cls_to_obj, kwargs: as :func:`poses_from_outputs`.

    Returns:
        A list (len B) of lists of :class:`PoseHypothesis`.
    """
    n_b = len(batch["points"])
    result = []
    for b in range(n_b):
        args: dict[str, Any]
        if oracle:
            args = oracle_outputs(batch_item(batch, b))
        else:
            if outputs is None:
                raise So3poseError("poses_for_batch: network outputs are required unless oracle")
            args = network_outputs(batch["points"][b], batch_item(dict(outputs), b))
        if kwargs.get("search") and "depth" in batch and "K_depth" in batch:
            args["depth"], args["K_depth"] = batch["depth"][b], batch["K_depth"][b]
            if "plane_mask" in batch:
                args["plane_mask"] = batch["plane_mask"][b]
        result.append(
            poses_from_outputs(kp_model=kp_model, cls_to_obj=cls_to_obj, **args, **kwargs)
        )
    return result
