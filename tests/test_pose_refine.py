"""Tests of so3pose.pose_refine: steps 4-6 of the pose pipeline, each on its own."""

import numpy as np

import so3pose.pose_refine as pose_refine
from so3pose.geometry import geodesic_angle, random_rotmat, rotvec_to_rotmat
from so3pose.pose_refine import (
    LabelledDepth,
    labelled_pixels,
    refine_pose,
    release_and_search_again,
)


def test_labelled_pixels_are_finite_and_of_the_class():
    pts = np.arange(15.0).reshape(5, 3)
    pts[1, 2] = np.nan
    labelled = LabelledDepth(pts, np.array([3, 3, 0, 3, 1]), np.zeros((2, 2)), np.eye(3))
    np.testing.assert_array_equal(labelled_pixels(labelled, 3), [True, False, False, True, False])


def _l_shape(rng) -> np.ndarray:
    """(600, 3) points of an asymmetric L-shaped solid's surface, object frame, metres."""
    a = rng.uniform([-0.06, -0.02, -0.01], [0.06, 0.02, 0.01], (400, 3))
    b = rng.uniform([0.03, 0.02, -0.01], [0.06, 0.08, 0.01], (200, 3))
    return np.concatenate([a, b])


def test_refine_pose_icp_and_search(rng):
    model = _l_shape(rng)
    R_gt, t_gt = random_rotmat(rng=rng), np.array([0.02, -0.01, 0.6])
    observed = model @ R_gt.T + t_gt
    near = rotvec_to_rotmat(np.deg2rad(8) * np.array([0.6, 0.0, 0.8])) @ R_gt
    kw = dict(labelled=None, icp_max_iters=50, icp_max_corr_dist=0.03)
    R, t = refine_pose(model, observed, near, t_gt + 0.005, search=False, **kw)
    assert np.degrees(geodesic_angle(R, R_gt)) < 0.5 and np.linalg.norm(t - t_gt) < 1e-3
    far = rotvec_to_rotmat(np.deg2rad(150) * np.array([0.0, 0.6, 0.8])) @ R_gt
    R_icp, _ = refine_pose(model, observed, far, t_gt, search=False, **kw)
    R_s, t_s = refine_pose(model, observed, far, t_gt, search=True, **kw)
    assert np.degrees(geodesic_angle(R_icp, R_gt)) > 20  # ICP alone stays in the wrong basin
    assert np.degrees(geodesic_angle(R_s, R_gt)) < 1.0 and np.linalg.norm(t_s - t_gt) < 2e-3


def test_release_and_search_again_releases_a_bleed(rng, monkeypatch):
    """Object 0's segmentation took points of object 1; object 1's pose explains them."""
    box = rng.uniform(-0.03, 0.03, (300, 3))
    I = np.eye(3)
    poses = [(I, np.array([-0.05, 0.0, 0.5])), (I, np.array([0.05, 0.0, 0.5]))]
    own = [box + poses[0][1], box + poses[1][1]]
    points = np.concatenate(own)
    labels = np.array([1] * 300 + [2] * 300)
    bleed = np.arange(300, 330)  # 10 % of object 1's points labelled as class 1 (object 0)
    labels[bleed] = 1
    labelled = LabelledDepth(points, labels, np.zeros((4, 4)), np.eye(3))
    calls = []

    def fake_search(model, obs, R, t, *args):
        calls.append(obs)
        return R, t + 1.0

    monkeypatch.setattr(pose_refine, "search_then_icp", fake_search)
    models = {0: box, 1: box}
    out = release_and_search_again(poses, models, [1, 2], labelled, icp_max_iters=5,
                                   icp_max_corr_dist=0.02)  # fmt: skip
    assert len(calls) == 1  # object 0 only; object 1 lost nothing
    np.testing.assert_array_equal(calls[0], own[0])  # its own points, the bleed released
    np.testing.assert_array_equal(out[0][1], poses[0][1] + 1.0)
    assert out[1] is poses[1] and poses[0][1][0] == -0.05  # the input list is not changed
    # One searched object: nothing to compare against, no change.
    assert release_and_search_again(poses, {0: box}, [1, 2], labelled, icp_max_iters=5,
                                    icp_max_corr_dist=0.02) is poses  # fmt: skip
    assert len(calls) == 1
