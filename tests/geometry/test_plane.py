"""Tests of so3pose.geometry.plane: the dominant plane by RANSAC + least squares."""

import numpy as np
import pytest

from so3pose.errors import So3poseError
from so3pose.geometry.plane import Plane, fit_dominant_plane, plane_distances


def _tilted_table(rng, n=3000, noise=0.0):
    """Points of the plane z = 1 + 0.2 x - 0.1 y (camera frame), with axial noise."""
    xy = rng.uniform(-0.5, 0.5, (n, 2))
    z = 1.0 + 0.2 * xy[:, 0] - 0.1 * xy[:, 1] + rng.normal(0, noise, n)
    return np.c_[xy, z]


def test_recovers_a_known_plane_among_outliers(rng):
    table = _tilted_table(rng, noise=0.002)
    clutter = rng.uniform([-0.3, -0.3, 0.5], [0.3, 0.3, 0.9], (1500, 3))  # a third off the plane
    plane = fit_dominant_plane(np.r_[table, clutter], 0.008, rng)
    n_true = np.array([0.2, -0.1, -1.0]) / np.linalg.norm([0.2, -0.1, -1.0])
    d_true = 1.0 / np.linalg.norm([0.2, -0.1, -1.0])
    n_true, d_true = -n_true if d_true < 0 else n_true, abs(d_true)
    assert abs(abs(plane.normal @ n_true) - 1) < 1e-4
    np.testing.assert_allclose(plane.normal, n_true, atol=1e-2)  # oriented to the camera
    assert plane.offset > 0 and abs(plane.offset - d_true) < 2e-3
    assert 0.6 < plane.inlier_fraction < 0.72


def test_exact_plane_is_fit_exactly(rng):
    table = _tilted_table(rng)
    plane = fit_dominant_plane(table, 0.001, rng)
    assert np.abs(plane_distances(table, plane)).max() < 1e-12
    assert plane.inlier_fraction == 1.0


def test_plane_distances_against_point_to_plane_formula(rng):
    pts = rng.normal(size=(50, 3))
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    plane = Plane(n, 0.5, 1.0)
    # brute force: distance along the normal from the plane's foot point -0.5 n
    foot = -0.5 * n
    expected = np.array([(p - foot) @ n for p in pts])
    np.testing.assert_allclose(plane_distances(pts, plane), expected, atol=1e-14)


def test_degenerate_input(rng):
    assert fit_dominant_plane(np.zeros((2, 3)), 0.01, rng) is None
    line = np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0])
    assert fit_dominant_plane(line, 0.01, rng) is None
    with pytest.raises(So3poseError, match="threshold"):
        fit_dominant_plane(np.zeros((10, 3)), 0.0, rng)
    with pytest.raises(So3poseError, match=r"\(M, 3\)"):
        fit_dominant_plane(np.zeros((10, 2)), 0.01, rng)
