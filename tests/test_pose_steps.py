"""Tests of the step functions of so3pose.pose, one step each (the whole pipeline: test_pose.py;
steps 4-6: test_pose_refine.py)."""

import numpy as np
import pytest
import torch

from so3pose.errors import So3poseError
from so3pose.geometry import random_rotmat
from so3pose.pose import (
    CentreVotes,
    ClassPoints,
    check_outputs,
    dense_labels,
    fit_keypoint_poses,
    group_by_class,
    label_depth,
    observed_points,
    pose_scores,
    vote_centres,
    vote_keypoints,
)
from so3pose.pose_refine import LabelledDepth


def groups_of(labels: np.ndarray, classes: list[int]) -> ClassPoints:
    return group_by_class(torch.as_tensor(labels), classes, 1)


def test_check_outputs_converts_and_selects_classes():
    n, k = 5, 2
    kp_model = {c: np.zeros((k + 1, 3)) for c in (0, 1, 2, 3)}
    args = (np.zeros((k, n, 3)), np.zeros((1, n, 3)), kp_model, {0: 9, 1: 4, 3: 6, 7: 8})
    inp = check_outputs(np.zeros((n, 3), np.int32), np.zeros(n, np.int32), *args)
    assert inp.points.dtype == torch.float64 and inp.kp_ofst.dtype == torch.float64
    assert inp.labels.dtype == torch.int64
    assert inp.classes == [1, 3]  # > 0 and in both mappings
    half = check_outputs(torch.zeros(n, 3, dtype=torch.float16), np.zeros(n), *args)
    assert half.points.dtype == torch.float32 and half.ctr_ofst.dtype == torch.float32
    with pytest.raises(So3poseError, match="labels"):
        check_outputs(np.zeros((n, 3)), np.zeros(n + 1), *args)
    with pytest.raises(So3poseError, match=r"kp_model\[3\]"):
        wrong = {1: kp_model[1], 3: np.zeros((k, 3))}  # K rows: the centre is missing
        check_outputs(np.zeros((n, 3)), np.zeros(n), *args[:2], wrong, args[3])


def test_group_by_class_matches_a_loop(rng):
    labels = rng.integers(-1, 6, 300)
    classes = [1, 2, 4, 5, 9]
    counts = {c: int((labels == c).sum()) for c in classes}
    min_points = sorted(counts.values())[2]  # some classes fall below, 9 has none
    groups = group_by_class(torch.as_tensor(labels), classes, min_points)
    want = [c for c in classes if counts[c] >= min_points]
    assert groups.classes == want and 9 not in want
    assert groups.idx.shape == (len(want), max(counts[c] for c in want))
    for row, c in enumerate(want):
        n_c = counts[c]
        np.testing.assert_array_equal(groups.idx[row, :n_c].numpy(), np.flatnonzero(labels == c))
        assert groups.mask[row, :n_c].all() and not groups.mask[row, n_c:].any()
    none = group_by_class(torch.as_tensor(labels), [9], 1)
    assert none.classes == [] and none.idx.shape == (0, 0) and none.mask.dtype == torch.bool


def test_vote_centres_finds_the_centre_among_outliers(rng):
    n_a, n_b = 100, 40
    labels = np.array([1] * n_a + [2] * n_b)
    points = torch.as_tensor(rng.uniform(-0.1, 0.1, (n_a + n_b, 3)) + [0, 0, 1])
    centre = np.array([0.02, -0.01, 0.95])
    votes = centre + rng.normal(0, 0.001, (n_a, 3))
    bad = rng.random(n_a) < 0.3
    votes[bad] += rng.uniform(0.2, 0.4, (bad.sum(), 3))  # bad voters, far from the centre
    ctr_ofst = torch.zeros(1, n_a + n_b, 3, dtype=torch.float64)
    ctr_ofst[0, :n_a] = points[:n_a] - torch.as_tensor(votes)
    ctr_ofst[0, n_a:] = float("nan")  # class 2: diverged outputs
    groups = groups_of(labels, [1, 2])
    res = vote_centres(points, ctr_ofst, groups, 0.02, tol=1e-6, n_seeds=16, inlier_radius=0.01)
    assert isinstance(res, CentreVotes)
    np.testing.assert_allclose(res.mode[0].numpy(), centre, atol=1e-3)
    np.testing.assert_array_equal(res.inliers[0, :n_a].numpy(), ~bad)
    assert int(res.n_inliers[0]) == (~bad).sum() and res.finite.tolist() == [True, False]
    # No inlier at all: every point of the class is kept for the keypoint votes.
    assert int(res.n_inliers[1]) == 0
    np.testing.assert_array_equal(res.inliers[1].numpy(), groups.mask[1].numpy())


def test_vote_keypoints_uses_only_the_inliers(rng):
    n, k = 60, 3
    labels = np.ones(n, np.int64)
    points = torch.as_tensor(rng.uniform(-0.1, 0.1, (n, 3)))
    kps = rng.uniform(-0.2, 0.2, (k, 3))
    inliers = torch.as_tensor(rng.random((1, n)) < 0.4)
    votes = np.broadcast_to(kps[:, None], (k, n, 3)).copy()
    votes[:, ~inliers[0].numpy()] = kps[:, None] + 0.3  # a larger cluster, but of non-inliers
    votes[2, inliers[0].numpy()] = np.nan  # keypoint 2: no finite inlier vote
    kp_ofst = points[None] - torch.as_tensor(votes)
    modes, finite = vote_keypoints(points, kp_ofst, groups_of(labels, [1]), inliers, 0.02,
                                   tol=1e-7, n_seeds=8)  # fmt: skip
    assert modes.shape == (1, k, 3) and finite.tolist() == [[True, True, False]]
    np.testing.assert_allclose(modes[0, :2].numpy(), kps[:2], atol=1e-9)


def test_fit_keypoint_poses_exact_and_leaves_out_diverged_vote_sets(rng):
    k = 8
    kp_model = {c: rng.uniform(-0.05, 0.05, (k + 1, 3)) for c in (1, 2)}
    gt = {c: (random_rotmat(rng=rng), rng.uniform(-0.3, 0.3, 3)) for c in (1, 2)}
    voted = torch.as_tensor(np.stack([kp_model[c] @ gt[c][0].T + gt[c][1] for c in (1, 2)]))
    voted[1, 3] = 5.0  # class 2, keypoint 3: a meaningless mode from non-finite votes
    finite = torch.ones(2, k, dtype=torch.bool)
    ones = torch.ones(2, dtype=torch.int64)
    centres = CentreVotes(voted[:, k], ones[:, None].bool(), ones, ones.bool())
    _, t_all = fit_keypoint_poses(kp_model, [1, 2], voted[:, :k], finite, centres)
    assert float(torch.linalg.norm(t_all[1] - torch.as_tensor(gt[2][1]))) > 1e-2
    finite[1, 3] = False
    R, t = fit_keypoint_poses(kp_model, [1, 2], voted[:, :k], finite, centres)
    assert R.dtype == torch.float64 and R.shape == (2, 3, 3) and t.shape == (2, 3)
    for i, c in enumerate((1, 2)):
        np.testing.assert_allclose(R[i].numpy(), gt[c][0], atol=1e-9)
        np.testing.assert_allclose(t[i].numpy(), gt[c][1], atol=1e-9)


def test_pose_scores_by_brute_force(rng):
    labels = rng.integers(0, 4, 200)
    probs = rng.uniform(0.2, 1.0, 200)
    groups = groups_of(labels, [1, 2, 3])
    n_in = torch.tensor([10, 0, 25])
    scores = pose_scores(groups, n_in, probs, 200)
    for row, c in enumerate((1, 2, 3)):
        mine = labels == c
        want = probs[mine].mean() * int(n_in[row]) / mine.sum()
        assert float(scores[row]) == pytest.approx(want, rel=1e-12)
    ground_truth = pose_scores(groups, n_in, None, 200)
    np.testing.assert_allclose(ground_truth.numpy(), n_in.numpy() / groups.mask.sum(1).numpy())
    with pytest.raises(So3poseError, match="seg_probs"):
        pose_scores(groups, n_in, probs[:-1], 200)


def test_label_depth_is_dense_labels_in_float64(rng):
    K = np.array([[40.0, 0, 10], [0, 40.0, 8], [0, 0, 1]])
    depth = rng.uniform(0.5, 0.6, (16, 20)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = 0
    points = torch.as_tensor(rng.uniform(-0.1, 0.1, (30, 3)) + [0, 0, 0.55], dtype=torch.float32)
    labels = torch.as_tensor(rng.integers(0, 3, 30))
    res = label_depth(points, labels, torch.as_tensor(depth), torch.as_tensor(K))
    want_pts, want_lab = dense_labels(points.double().numpy(), labels.numpy(),
                                      depth.astype(np.float64), K)  # fmt: skip
    assert isinstance(res, LabelledDepth) and res.depth.dtype == np.float64
    np.testing.assert_array_equal(res.points, want_pts)
    np.testing.assert_array_equal(res.labels, want_lab)
    np.testing.assert_array_equal(res.K, K)
    assert 0 < (res.labels > 0).sum() < len(res.labels)


def test_observed_points_of_the_class(rng):
    labels = np.array([2, 1, 2, 0, 2, 1])
    pts = torch.as_tensor(rng.uniform(0, 1, (6, 3)))
    pts[4, 1] = float("inf")
    groups = groups_of(labels, [1, 2])
    np.testing.assert_array_equal(observed_points(pts, groups, 1, None), pts[[0, 2]].numpy())
    dense = rng.uniform(0, 1, (5, 3))
    dense[3, 0] = np.nan
    labelled = LabelledDepth(dense, np.array([2, 0, 2, 2, 1]), np.zeros((2, 2)), np.eye(3))
    np.testing.assert_array_equal(observed_points(pts, groups, 1, labelled), dense[[0, 2]])
    np.testing.assert_array_equal(observed_points(pts, groups, 0, labelled), dense[[4]])
