"""Surface normals from a depth image (vectorised, no compiled extension).

The depth image is back-projected to an organised point cloud ``P (H, W, 3)``; per pixel, a
tangent along the image rows and one along the columns are taken by finite differences of
``P``, and the normal is their cross product. Per direction the difference is central when both
neighbours are usable, one-sided when only one is, and missing when neither is; a neighbour is
unusable when its depth is missing or differs from the centre's by more than
``max_rel_jump * z`` (a depth discontinuity, e.g. an object edge in front of the background).
On a plane the result is exact; on smooth surfaces central differences are second-order
accurate.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from so3pose.errors import So3poseError
from so3pose.geometry.camera import _check_depth, _check_K

__all__ = ["normals_at_pixels", "normals_from_depth"]


def _tangent(P: np.ndarray, valid: np.ndarray, axis: int, step: int, max_rel_jump: float):
    """Finite-difference tangent of ``P (3, H, W)`` along ``axis`` (1 rows, 2 columns).

    The pair (i, i + step) is usable when both depths are valid and differ by at most
    ``max_rel_jump`` times the smaller one. The tangent at i is the mean of its usable forward
    difference ``P[i + step] - P[i]`` and backward difference ``P[i] - P[i - step]`` (a central
    difference when both are usable), or 0 when neither is. Returns (3, H, W).
    """
    out = np.zeros_like(P)
    n = P.shape[axis]
    if step >= n:
        return out

    if axis == 1:
        lo_p, hi_p = P[:, :-step], P[:, step:]
        lo_v, hi_v = valid[:-step], valid[step:]
    else:
        lo_p, hi_p = P[..., :-step], P[..., step:]
        lo_v, hi_v = valid[..., :-step], valid[..., step:]
    D = hi_p - lo_p  # forward difference of the lower pixel = backward one of the upper
    ok = lo_v & hi_v & (np.abs(D[2]) <= max_rel_jump * np.minimum(lo_p[2], hi_p[2]))
    D *= ok
    count = np.zeros(valid.shape, dtype=P.dtype)
    if axis == 1:
        count[:-step] += ok
        count[step:] += ok
        out[:, :-step] += D
        out[:, step:] += D
    else:
        count[..., :-step] += ok
        count[..., step:] += ok
        out[..., :-step] += D
        out[..., step:] += D
    out /= np.maximum(count, 1)
    return out


def _oriented_normals(tu: np.ndarray, tv: np.ndarray, P: np.ndarray, valid: np.ndarray):
    """Unit normals ``tu x tv`` oriented towards the camera, zero where they are undefined.

    Args:
        tu, tv: (3, ...) tangents along u and v; P: (3, ...) camera-frame points (metres);
            valid: (...) bool, pixels with depth.

    Returns:
        (3, ...) float64 unit normals with dot(n, P) <= 0; zeros where not valid or where the
        tangents are parallel or missing.
    """
    n = np.stack(
        [
            tu[1] * tv[2] - tu[2] * tv[1],
            tu[2] * tv[0] - tu[0] * tv[2],
            tu[0] * tv[1] - tu[1] * tv[0],
        ]
    )
    norm = np.sqrt(np.einsum("k...,k...->...", n, n))
    # |n| must be well above the rounding of |tu| |tv| (parallel or missing tangents give 0).
    scale = np.sqrt(np.einsum("k...,k...->...", tu, tu) * np.einsum("k...,k...->...", tv, tv))
    ok = valid & (norm > 1e-12 * scale) & (scale > 0)
    # Orient towards the camera: flip where dot(n, p) > 0; zero where not ok.
    sign = np.where(np.einsum("k...,k...->...", n, P) > 0, -1.0, 1.0)
    inv = np.where(ok, sign / np.where(ok, norm, 1.0), 0.0)
    return n * inv


def normals_from_depth(depth: Any, K: Any, max_rel_jump: float = 0.05, step: int = 1) -> np.ndarray:
    """Unit surface normals of every pixel of a depth image, in the camera frame.

    Args:
        depth: (H, W) depth (z) in metres; 0 or non-finite = missing.
        K: (3, 3) intrinsics (pixel centres at +0.5, see ``so3pose.geometry.camera``).
        max_rel_jump: two neighbouring pixels whose depths differ by more than ``max_rel_jump``
            times the smaller depth are across a discontinuity; their difference is not used.
        step: pixel offset of the finite differences. 1 is exact on planes and best on clean
            (rendered) depth; on real sensor depth 2 or 3 averages out noise (on a YCB-Video
            Kinect frame the median angle between neighbouring normals drops from ~15° at 1
            to ~9° at 2 and ~7° at 3).

    Returns:
        (H, W, 3) float32 unit normals, camera frame, oriented towards the camera
        (``dot(n, p) <= 0`` for the pixel's point ``p``); (0, 0, 0) where the depth is missing
        or no usable neighbour exists along rows or along columns. Never NaN.

    Example:
        >>> K = np.array([[100.0, 0.0, 2.0], [0.0, 100.0, 1.5], [0.0, 0.0, 1.0]])
        >>> depth = np.full((3, 4), 2.0)  # a wall 2 m in front of the camera
        >>> depth[:, 3] = 0.0  # the last column has no depth
        >>> normals_from_depth(depth, K)[..., 2]  # z of the normals: towards the camera
        array([[-1., -1., -1.,  0.],
               [-1., -1., -1.,  0.],
               [-1., -1., -1.,  0.]], dtype=float32)
    """
    if not isinstance(step, (int, np.integer)) or step < 1:
        raise So3poseError(f"step: expected a positive int, got {step!r}")
    if not max_rel_jump > 0:
        raise So3poseError(f"max_rel_jump: expected a positive number, got {max_rel_jump!r}")
    z = _check_depth(depth)
    Km = _check_K(K)
    H, W = z.shape
    # Planar (3, H, W) layout: every operation below runs on contiguous (H, W) planes.
    y = ((np.arange(H) + 0.5 - Km[1, 2]) / Km[1, 1])[:, None]
    x = (np.arange(W)[None, :] + 0.5 - Km[0, 2] - Km[0, 1] * y) / Km[0, 0]
    P = np.stack([x * z, y * z, z])
    valid = z > 0
    tu = _tangent(P, valid, 2, int(step), float(max_rel_jump))  # along u (columns)
    tv = _tangent(P, valid, 1, int(step), float(max_rel_jump))  # along v (rows)
    n = _oriented_normals(tu, tv, P, valid)
    out = np.empty((H, W, 3), dtype=np.float32)
    for k in range(3):  # three channel planes, not pixels
        out[..., k] = n[k]
    return out


def normals_at_pixels(
    depth: Any, K: Any, pix_idx: Any, max_rel_jump: float = 0.05, step: int = 1
) -> np.ndarray:
    """The normals of :func:`normals_from_depth` at the given pixels only.

    Equal to ``normals_from_depth(depth, K, max_rel_jump, step).reshape(-1, 3)[pix_idx]`` (same
    differences, discontinuity test, orientation and zeros), computed from each pixel's four
    neighbours at ``step``: for a few thousand sampled points of a 640x480 image it costs a
    fraction of the full-image version.

    Args:
        depth: (H, W) depth (z) in metres; 0 or non-finite = missing.
        K: (3, 3) intrinsics.
        pix_idx: (M,) flat pixel indices ``v * W + u`` (any order, repeats allowed).
        max_rel_jump, step: as :func:`normals_from_depth`.

    Returns:
        (M, 3) float32 unit normals (camera frame, towards the camera) or zeros.
    """
    if not isinstance(step, (int, np.integer)) or step < 1:
        raise So3poseError(f"step: expected a positive int, got {step!r}")
    if not max_rel_jump > 0:
        raise So3poseError(f"max_rel_jump: expected a positive number, got {max_rel_jump!r}")
    z = _check_depth(depth)
    Km = _check_K(K)
    H, W = z.shape
    pix = np.asarray(pix_idx)
    if pix.ndim != 1 or not np.issubdtype(pix.dtype, np.integer):
        raise So3poseError(f"pix_idx: expected a 1-D integer array, got {pix.dtype} {pix.shape}")
    pix = pix.astype(np.int64)
    if pix.size and (pix.min() < 0 or pix.max() >= H * W):
        raise So3poseError(f"pix_idx: indices must be in [0, {H * W}) for a {H}x{W} image")
    zf = z.reshape(-1)
    v, u = np.divmod(pix, W)
    fx, s, cx, fy, cy = Km[0, 0], Km[0, 1], Km[0, 2], Km[1, 1], Km[1, 2]
    jump = float(max_rel_jump)
    step = int(step)

    def point(uu: np.ndarray, vv: np.ndarray, zz: np.ndarray) -> np.ndarray:
        y = (vv + 0.5 - cy) / fy
        x = (uu + 0.5 - cx - s * y) / fx
        return np.stack([x * zz, y * zz, zz])  # (3, M), as normals_from_depth's P

    z0 = zf[pix]
    p0 = point(u, v, z0)
    valid0 = z0 > 0

    def tangent(du: int, dv: int) -> np.ndarray:
        total = np.zeros_like(p0)
        count = np.zeros(len(pix))
        for sign in (1, -1):  # forward difference first, as normals_from_depth adds them
            uu, vv = u + sign * du, v + sign * dv
            inside = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
            zn = np.where(inside, zf[np.where(inside, vv * W + uu, 0)], 0.0)
            pn = point(uu, vv, zn)
            lo_z, hi_z = (z0, zn) if sign > 0 else (zn, z0)
            d = (pn - p0) if sign > 0 else (p0 - pn)
            ok = valid0 & (zn > 0) & (np.abs(hi_z - lo_z) <= jump * np.minimum(lo_z, hi_z))
            total += d * ok
            count += ok
        return total / np.maximum(count, 1)

    tu, tv = tangent(step, 0), tangent(0, step)
    return _oriented_normals(tu, tv, p0, valid0).T.astype(np.float32)
