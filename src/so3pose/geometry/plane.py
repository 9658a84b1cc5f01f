"""The dominant plane of a point cloud (the table under the objects): RANSAC + least squares.

A tabletop RGB-D frame is mostly table: on 640x480 renders of the LM-O objects the support
plane holds a median 89 % of the valid depth pixels, so a uniform sample of 1024 points gives a
small, half-hidden object at a metre no point at all. :func:`fit_dominant_plane` finds that
plane so that sampling can leave it out (``so3pose.data.sampling``).

A plane is ``n . x + d = 0`` with unit normal ``n`` (3,) and offset ``d`` (metres); the signed
distance of a point ``x`` is ``n . x + d``. The normal is oriented towards the camera (the
origin of the camera frame lies on its positive side, ``d > 0``).
"""

from dataclasses import dataclass

import numpy as np

from so3pose.errors import So3poseError

__all__ = ["Plane", "fit_dominant_plane", "plane_distances"]


@dataclass(frozen=True)
class Plane:
    """A plane ``normal . x + offset = 0`` (camera frame, metres) and its RANSAC support."""

    normal: np.ndarray
    """(3,) unit normal, pointing to the camera side."""
    offset: float
    """``d`` in metres (>= 0: the camera origin is on the normal's side)."""
    inlier_fraction: float
    """Share of the fitted points within the threshold of the final plane."""


def plane_distances(points: np.ndarray, plane: Plane) -> np.ndarray:
    """Signed distances (M,) in metres of ``points`` (M, 3) to ``plane``.

    >>> p = Plane(np.array([0.0, 0.0, 1.0]), -1.0, 1.0)   # the plane z = 1
    >>> plane_distances(np.array([[0.0, 0.0, 1.5], [2.0, 3.0, 1.0]]), p).tolist()
    [0.5, 0.0]
    """
    return np.asarray(points, np.float64) @ plane.normal + plane.offset


def _least_squares_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total least-squares plane of (M >= 3, 3) points: least-variance normal, through the mean."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    n = vt[-1]
    return n, -float(n @ centre)


def fit_dominant_plane(
    points: np.ndarray,
    threshold: float,
    rng: np.random.Generator,
    n_hypotheses: int = 128,
    max_points: int = 4096,
) -> Plane | None:
    """The plane with the most points within ``threshold``, refined by least squares.

    RANSAC on at most ``max_points`` of the points (drawn at random): ``n_hypotheses`` planes
    through three random points each, scored all at once by their inlier counts; the best one
    is refined by a total-least-squares fit to its inliers, twice.

    Args:
        points: (M, 3) points, camera frame, metres.
        threshold: inlier distance, metres (> 0).
        rng: random generator (the subsample and the hypotheses).
        n_hypotheses: number of random three-point planes.
        max_points: size of the random subsample the hypotheses are scored on.

    Returns:
        the plane (normal towards the camera origin), or ``None`` for fewer than 3 points or
        when every hypothesis is degenerate (collinear points).

    >>> rng = np.random.default_rng(0)
    >>> xy = rng.uniform(-1, 1, (500, 2))
    >>> table = np.c_[xy, 1.0 + 0.1 * xy[:, 0]]            # z = 1 + 0.1 x
    >>> box = rng.uniform([-0.1, -0.1, 0.7], [0.1, 0.1, 0.9], (100, 3))
    >>> plane = fit_dominant_plane(np.r_[table, box], 0.005, rng)
    >>> bool(np.abs(plane_distances(table, plane)).max() < 1e-9), round(plane.inlier_fraction, 2)
    (True, 0.83)
    """
    if not threshold > 0:
        raise So3poseError(f"plane threshold must be positive, got {threshold}")
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise So3poseError(f"points: expected (M, 3), got {pts.shape}")
    if len(pts) < 3:
        return None
    sub = pts[rng.choice(len(pts), max_points, replace=False)] if len(pts) > max_points else pts
    triples = sub[rng.integers(0, len(sub), (n_hypotheses, 3))]  # (H, 3, 3)
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    if not ok.any():
        return None
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("hi,hi->h", normals, triples[ok, 0])
    dist = sub.astype(np.float32) @ normals.T.astype(np.float32) + offsets.astype(np.float32)
    counts = (np.abs(dist) < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    n, d = normals[best], float(offsets[best])
    for _ in range(2):  # refine on the inliers of the current plane
        inl = np.abs(sub @ n + d) < threshold
        if inl.sum() < 3:
            break
        n, d = _least_squares_plane(sub[inl])
    if d < 0:
        n, d = -n, -d
    inlier_fraction = float(np.mean(np.abs(sub @ n + d) < threshold))
    return Plane(normal=n, offset=d, inlier_fraction=inlier_fraction)
