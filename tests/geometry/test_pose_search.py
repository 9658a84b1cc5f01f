"""Tests for so3pose.geometry.pose_search (multi-start ICP scored on the depth image)."""

import numpy as np
import pytest
import trimesh

from so3pose.errors import So3poseError
from so3pose.geometry import geodesic_angle, icp, rotvec_to_rotmat
from so3pose.geometry.pose_search import free_space_violation, search_pose

K = np.array([[300.0, 0.0, 80.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]])
H, W = 120, 160


def _mesh():
    """Asymmetric solid (object frame, m): a box with an off-centre rod."""
    box = trimesh.creation.box(extents=[0.10, 0.06, 0.04])
    rod = trimesh.creation.cylinder(radius=0.012, height=0.08)
    rod.apply_translation([0.03, 0.02, 0.05])
    return trimesh.util.concatenate([box, rod])


def _depth_of(mesh, R, t):
    """Ray-cast depth image (H, W) of the posed mesh (0 = no hit) and the visible points."""
    posed = mesh.copy()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    posed.apply_transform(T)
    v, u = np.mgrid[0:H, 0:W]
    dirs = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1],
                     np.ones_like(u, dtype=float)], -1).reshape(-1, 3)  # fmt: skip
    loc, ray, _ = posed.ray.intersects_location(np.zeros_like(dirs), dirs, multiple_hits=False)
    depth = np.zeros(H * W)
    depth[ray] = loc[:, 2]
    return depth.reshape(H, W), loc


def _pose():
    """A pose that shows the rod to the camera (20 % of the visible points; with the rod hidden
    the view is ambiguous: the box alone is symmetric under a half turn)."""
    R = rotvec_to_rotmat(np.array([2.5, 0.4, 0.3]))
    return R, np.array([0.01, -0.02, 0.45])


def test_free_space_violation_counts_model_points_the_camera_sees_through():
    depth = np.full((H, W), 1.0)
    pts = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    R = np.stack([np.eye(3)] * 3)
    t = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.5], [0.0, 0.0, 0.99]])  # front, behind, on
    np.testing.assert_allclose(free_space_violation(pts, R, t, depth, K, 0.015), [1.0, 0.0, 0.0])
    depth[:] = 0.0  # no valid depth anywhere: nothing to violate
    np.testing.assert_allclose(free_space_violation(pts, R, t, depth, K), [0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "settings",
    [{}, {"mid_keep": 0, "n_hypotheses": 256, "coarse_points": 50, "coarse_iters": 6}],
    ids=["defaults", "no_middle_stage"],
)
def test_search_recovers_a_pose_that_plain_icp_does_not(settings):
    mesh = _mesh()
    R_gt, t_gt = _pose()
    depth, visible = _depth_of(mesh, R_gt, t_gt)
    assert np.mean(((visible - t_gt) @ R_gt)[:, 2] > 0.021) > 0.1  # the rod is in view
    model = np.asarray(trimesh.sample.sample_surface(mesh, 800, seed=1)[0])
    obs = visible[:: max(1, len(visible) // 300)]
    # Wrong by 150 degrees about the model centroid, centre right (what a network gives when
    # it has learned where the object is, not how it is turned).
    c = model.mean(0)
    R0 = R_gt @ rotvec_to_rotmat(np.deg2rad(150) * np.array([0.0, 0.6, 0.8]))
    t0 = R_gt @ c + t_gt - R0 @ c
    R_icp, _, _ = icp(model, obs, R0, t0)
    assert np.rad2deg(geodesic_angle(R_icp, R_gt)) > 30  # local ICP stays in the wrong basin
    R, t, score = search_pose(model, obs, R0, t0, depth, K, **settings)
    assert np.rad2deg(geodesic_angle(R, R_gt)) < 3
    assert np.linalg.norm(t - t_gt) < 0.003
    assert 0.8 < score <= 1.0


def test_search_keeps_a_right_first_estimate_and_is_deterministic():
    mesh = _mesh()
    R_gt, t_gt = _pose()
    depth, visible = _depth_of(mesh, R_gt, t_gt)
    model = np.asarray(trimesh.sample.sample_surface(mesh, 800, seed=1)[0])
    first = search_pose(model, visible[::5], R_gt, t_gt, depth, K)
    second = search_pose(model, visible[::5], R_gt, t_gt, depth, K)
    assert np.rad2deg(geodesic_angle(first[0], R_gt)) < 2
    np.testing.assert_array_equal(first[0], second[0])


def test_search_without_enough_points_returns_the_first_estimate():
    R0, t0 = _pose()
    model = np.random.default_rng(0).normal(size=(50, 3))
    R, t, score = search_pose(model, np.zeros((2, 3)), R0, t0)
    np.testing.assert_array_equal(R, R0)
    np.testing.assert_array_equal(t, t0)
    assert score == -np.inf


def test_search_rejects_bad_arguments():
    R0, t0 = _pose()
    pts = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(So3poseError, match="n_hypotheses"):
        search_pose(pts, pts, R0, t0, n_hypotheses=0)
    with pytest.raises(So3poseError, match="R_init"):
        search_pose(pts, pts, 2 * R0, t0)
    with pytest.raises(So3poseError, match="observed_cam"):
        search_pose(pts, pts[:, :2], R0, t0)


def test_nearest_grid_is_within_its_bound_of_the_exact_nearest_point():
    from scipy.spatial import cKDTree

    from so3pose.geometry.pose_search import NearestGrid

    rng = np.random.default_rng(0)
    model = rng.uniform(-0.05, 0.05, (400, 3))
    grid = NearestGrid(model, cell=0.003, margin=0.02)
    q = rng.uniform(-0.08, 0.08, (5000, 3))
    d, j = grid.query(q, max_dist=0.02)
    d_true, _ = cKDTree(model).query(q)
    inside = np.all(np.abs(q) < 0.05 + 0.02 - 0.003, axis=1)  # well inside the grid
    hit = np.isfinite(d)
    np.testing.assert_allclose(d[hit], np.linalg.norm(q[hit] - model[j[hit]], axis=1))
    assert np.all(d[hit] >= d_true[hit] - 1e-12)
    assert np.all(d[hit] <= d_true[hit] + np.sqrt(3) * 0.003 + 1e-12)
    # inside the grid, every query whose true nearest point is close enough gets a pair
    assert np.all(hit[inside & (d_true < 0.02 - np.sqrt(3) * 0.003)])
    assert not hit[np.any(np.abs(q) > 0.05 + 0.02 + 0.003, axis=1)].any()  # outside: none


def test_explained_points_match_brute_force():
    from so3pose.geometry.pose_search import explained_points

    rng = np.random.default_rng(1)
    model = rng.uniform(-0.04, 0.04, (300, 3))
    R, t = rotvec_to_rotmat(np.array([0.4, -1.1, 0.7])), np.array([0.02, -0.01, 0.5])
    pts = (model[rng.integers(0, 300, 2000)] @ R.T + t) + rng.normal(0, 0.01, (2000, 3))
    got = explained_points(model, R, t, pts, 0.01)
    d = np.linalg.norm(pts[:, None] - (model @ R.T + t)[None], axis=-1).min(1)
    assert 200 < got.sum() < 1800  # both cases are exercised
    np.testing.assert_array_equal(got, d <= 0.01)
    assert not explained_points(model, R, t, np.zeros((0, 3)), 0.01).any()


def test_release_explained_moves_only_points_another_pose_explains_and_the_own_does_not():
    from so3pose.geometry.pose_search import release_explained

    # Points 0-5; object a is segmented on 0-3, b on 4-5.
    labelled = {"a": np.array([1, 1, 1, 1, 0, 0], bool), "b": np.array([0, 0, 0, 0, 1, 1], bool)}
    explained = {
        "a": np.array([1, 0, 1, 0, 0, 0], bool),  # a's pose explains 0 and 2
        "b": np.array([0, 1, 1, 0, 1, 0], bool),  # b's explains 1 (a's label), 2 (both), 4
    }
    out = release_explained(labelled, explained)
    np.testing.assert_array_equal(out["a"], [1, 0, 1, 1, 0, 0])  # 1 released; 2, 3 stay
    np.testing.assert_array_equal(out["b"], labelled["b"])  # a explains none of b's points
