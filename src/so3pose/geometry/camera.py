"""Pinhole camera: back-projection of depth images and projection of points.

Convention (as BOP's renderers): pixel ``(u, v)`` is (column, row) and covers the image area
``[u, u+1) x [v, v+1)``; its ray goes through the pixel centre ``(u + 0.5, v + 0.5)``. A point
projected to continuous image coordinates ``(x, y)`` lies in pixel ``(floor(x), floor(y))``.
The flat pixel index is ``v * W + u``.

Intrinsics ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (skew ``s`` usually 0); camera frame
x right, y down, z forward; depth is the z coordinate (not the ray length), in metres; a depth
of 0 (or non-finite) means "no measurement".
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from so3pose.errors import So3poseError
from so3pose.geometry.checks import check_shape

__all__ = [
    "backproject_depth",
    "backproject_pixels",
    "depth_to_xyz_image",
    "pixel_rays",
    "project_points",
]


def _check_K(K: Any, name: str = "K") -> np.ndarray:
    """Validate a single (3, 3) intrinsics matrix; return it as float64 numpy."""
    check_shape(K, "3 3", name)
    if isinstance(K, torch.Tensor):
        K = K.detach().cpu().numpy()
    K = np.asarray(K, dtype=np.float64)
    if not np.all(np.isfinite(K)):
        raise So3poseError(f"{name}: intrinsics contain NaN or inf")
    if K[0, 0] == 0 or K[1, 1] == 0:
        raise So3poseError(f"{name}: focal lengths fx = K[0,0] and fy = K[1,1] must be non-zero")
    return K


def _check_depth(depth: Any, name: str = "depth") -> np.ndarray:
    """Validate an (H, W) float depth image (metres); return float64 numpy, invalid set to 0."""
    if isinstance(depth, torch.Tensor):
        depth = depth.detach().cpu().numpy()
    depth = np.asarray(depth)
    check_shape(depth, "H W", name)
    if not np.issubdtype(depth.dtype, np.floating):
        # Integer depth is almost always a raw sensor/BOP PNG (mm or depth_scale units).
        raise So3poseError(
            f"{name}: expected float depth in metres, got dtype {depth.dtype} "
            "(convert raw depth PNGs with depth_scale first: metres = raw * depth_scale / 1000)"
        )
    depth = depth.astype(np.float64)
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)


def pixel_rays(H: int, W: int, K: Any) -> np.ndarray:
    """Ray directions with unit depth (z = 1) through every pixel centre.

    Args:
        H: image height, pixels.
        W: image width, pixels.
        K: (3, 3) intrinsics.

    Returns:
        (H, W, 3) float64, camera frame; ``rays[v, u] * z`` is the 3D point at depth ``z`` seen
        by pixel (u, v). ``rays[v, u] = ((u + .5 - cx - s * y) / fx, y, 1)``, ``y = (v + .5 -
        cy) / fy``.
    """
    if int(H) < 0 or int(W) < 0:
        raise So3poseError(f"image size must be non-negative, got H={H}, W={W}")
    K = _check_K(K)
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    u = np.arange(int(W), dtype=np.float64) + 0.5
    v = np.arange(int(H), dtype=np.float64) + 0.5
    y = np.broadcast_to(((v - cy) / fy)[:, None], (int(H), int(W)))
    x = (u[None, :] - cx - s * y) / fx
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def depth_to_xyz_image(depth: Any, K: Any) -> np.ndarray:
    """Organised point cloud: the camera-frame 3D point of every pixel.

    Args:
        depth: (H, W) depth (z) in metres; 0 or non-finite = missing.
        K: (3, 3) intrinsics.

    Returns:
        (H, W, 3) float64 points in the camera frame, metres; (0, 0, 0) where depth is missing.
    """
    d = _check_depth(depth)
    return pixel_rays(d.shape[0], d.shape[1], K) * d[..., None]


def backproject_depth(depth: Any, K: Any) -> tuple[np.ndarray, np.ndarray]:
    """Back-project the valid pixels of a depth image to camera-frame points.

    Args:
        depth: (H, W) depth (z) in metres; pixels with depth <= 0 or non-finite are skipped.
        K: (3, 3) intrinsics.

    Returns:
        pts_cam: (M, 3) float64 camera-frame points, metres, one per valid pixel;
            ``x = (u + 0.5 - cx) / fx * z`` (plus the skew term when ``K[0, 1] != 0``).
        pix_idx: (M,) int64 flat pixel indices ``v * W + u``, increasing (rows of ``pts_cam``
            are ordered by it).

    Example:
        >>> depth = np.zeros((2, 3))
        >>> depth[1, 2] = 2.0  # one valid pixel: column u = 2, row v = 1, 2 m away
        >>> K = np.array([[1.0, 0.0, 1.5], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
        >>> backproject_depth(depth, K)  # its ray passes the pixel centre (2.5, 1.5)
        (array([[2., 1., 2.]]), array([5]))
    """
    d = _check_depth(depth)
    pix_idx = np.flatnonzero(d > 0).astype(np.int64)
    return _backproject(d, _check_K(K), pix_idx), pix_idx


def _backproject(d: np.ndarray, K: np.ndarray, pix_idx: np.ndarray) -> np.ndarray:
    """(M, 3) points of the pixels ``pix_idx`` of a checked float64 depth image ``d``."""
    W = d.shape[1]
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    z = d.reshape(-1)[pix_idx]
    v, u = np.divmod(pix_idx, W)
    y = (v + 0.5 - cy) / fy
    x = (u + 0.5 - cx - s * y) / fx
    return np.stack([x * z, y * z, z], axis=-1)


def backproject_pixels(depth: Any, K: Any, pix_idx: Any) -> np.ndarray:
    """Back-project chosen pixels: ``backproject_depth``'s points for those pixels only.

    Args:
        depth: (H, W) depth (z) in metres.
        K: (3, 3) intrinsics.
        pix_idx: (M,) flat pixel indices ``v * W + u``; pixels without valid depth give
            points at the origin (z = 0).

    Returns:
        (M, 3) float64 camera-frame points, metres.
    """
    d = _check_depth(depth)
    pix = np.asarray(pix_idx)
    if pix.ndim != 1 or not np.issubdtype(pix.dtype, np.integer):
        raise So3poseError(f"pix_idx: expected a 1-D integer array, got {pix.dtype} {pix.shape}")
    if pix.size and (pix.min() < 0 or pix.max() >= d.size):
        raise So3poseError(f"pix_idx: indices must be in [0, {d.size}) for a {d.shape} image")
    return _backproject(d, _check_K(K), pix.astype(np.int64))


def project_points(pts_cam: Any, K: Any) -> Any:
    """Project camera-frame points to continuous image coordinates.

    Args:
        pts_cam: (*batch, N, 3) points in the camera frame, metres; numpy or torch.
        K: (3, 3) or (*batch, 3, 3) intrinsics (broadcast over N), same backend.

    Returns:
        (*batch, N, 2) image coordinates ``(x, y) = (fx X/Z + s Y/Z + cx, fy Y/Z + cy)``;
        the pixel is ``(floor(x), floor(y))``. Same backend as ``pts_cam``.

    Convention: points with Z <= 0 (behind the camera) give meaningless or non-finite
    coordinates; mask them (``pts_cam[..., 2] > 0``) before use.

    Example:
        >>> K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
        >>> xy = project_points(np.array([[0.25, -0.125, 1.0]]), K)
        >>> xy, np.floor(xy).astype(int)  # continuous coordinates, and the pixel (u, v)
        (array([[445. , 177.5]]), array([[445, 177]]))
    """
    check_shape(pts_cam, "*batch N 3", "pts_cam")
    check_shape(K, "*batch 3 3", "K")
    if isinstance(pts_cam, torch.Tensor):
        K = torch.as_tensor(K, dtype=pts_cam.dtype, device=pts_cam.device)
        X, Y, Z = pts_cam[..., 0], pts_cam[..., 1], pts_cam[..., 2]
        a, b = X / Z, Y / Z
        stack: Any = torch.stack
    else:
        pts_cam = np.asarray(pts_cam, dtype=np.float64)
        K = np.asarray(K, dtype=np.float64)
        X, Y, Z = pts_cam[..., 0], pts_cam[..., 1], pts_cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = X / Z, Y / Z
        stack = np.stack
    fx, s, cx = K[..., 0, 0, None], K[..., 0, 1, None], K[..., 0, 2, None]
    fy, cy = K[..., 1, 1, None], K[..., 1, 2, None]
    return stack([fx * a + s * b + cx, fy * b + cy], -1)
