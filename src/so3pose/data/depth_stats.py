"""Statistics of a depth image that tell a sensor's depth from a clean render.

Three numbers, computed the same way on real frames and on renders (``benchmarks/realism.py``
prints them side by side):

- **invalid fraction**: share of the pixels without depth (0).
- **invalid near edges**: share of invalid pixels among the pixels within ``radius`` (3) px of a
  depth edge. Edges are found on the depth with its holes filled by the nearest valid pixel: a
  pixel is an edge where a 4-neighbour differs by more than ``EDGE_JUMP`` of its depth
  (structured-light sensors lose depth at occluding edges; a clean render loses none).
- **plane noise**: on the frame's dominant plane (the table), the residual RMS (metres) of a
  least-squares plane fitted to each ``patch`` x ``patch`` block of valid inlier pixels, median
  per depth band. Local fits remove the table's large-scale shape and lens distortion; what
  remains is the sensor's axial noise and quantisation.
- **invalid on dark / bright surfaces** (frames with a colour image): share of invalid pixels
  away from depth edges (outside the ``radius`` band) among the darkest and among the brightest
  quarter of each frame's pixels by luminance. Structured light loses its pattern on dark,
  IR-absorbing surfaces: on real frames the first is several times the second.

Depth is (H, W) metres with 0 = missing; K (3, 3) pinhole; colour (H, W, 3) uint8 RGB.
"""

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from so3pose.geometry import backproject_pixels
from so3pose.geometry.plane import fit_dominant_plane

__all__ = [
    "DepthStats",
    "dark_bright_masks",
    "depth_edges",
    "depth_stats",
    "edge_band",
    "luminance",
    "plane_patch_noise",
]

EDGE_JUMP = 0.03
"""A depth edge: a 4-neighbour more than this share of the depth away (3 cm at 1 m)."""
DEPTH_BANDS = ((0.6, 0.8), (0.8, 1.0), (1.0, 1.2))
"""Depth bands (metres) of the plane noise."""


@dataclass
class DepthStats:
    """The statistics of one or more frames (see the module docstring)."""

    invalid_fraction: float
    invalid_near_edges: float
    plane_noise: dict[tuple[float, float], float]
    """Depth band (m) -> median patch residual RMS (m); NaN where no patch fell in the band."""
    n_patches: dict[tuple[float, float], int]
    invalid_dark: float = float("nan")
    """Invalid share away from edges in each frame's darkest luminance quarter (NaN: no
    colour)."""
    invalid_bright: float = float("nan")
    """The same in the brightest quarter."""


def depth_edges(depth: np.ndarray, jump: float = EDGE_JUMP) -> np.ndarray:
    """(H, W) bool edge pixels of ``depth`` with its holes filled by the nearest valid pixel.

    >>> d = np.ones((4, 6), np.float32); d[:, 3:] = 2.0; d[1, 1] = 0.0
    >>> depth_edges(d).astype(int)
    array([[0, 0, 1, 1, 0, 0],
           [0, 0, 1, 1, 0, 0],
           [0, 0, 1, 1, 0, 0],
           [0, 0, 1, 1, 0, 0]])
    """
    d = np.asarray(depth, np.float64)
    valid = d > 0
    if not valid.any():
        return np.zeros(d.shape, bool)
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    filled = d[tuple(idx)]
    edge = np.zeros(d.shape, bool)
    dv = np.abs(np.diff(filled, axis=0)) > jump * np.minimum(filled[1:], filled[:-1])
    du = np.abs(np.diff(filled, axis=1)) > jump * np.minimum(filled[:, 1:], filled[:, :-1])
    edge[1:] |= dv
    edge[:-1] |= dv
    edge[:, 1:] |= du
    edge[:, :-1] |= du
    return edge


def edge_band(depth: np.ndarray, radius: int = 3, jump: float = EDGE_JUMP) -> np.ndarray:
    """(H, W) bool: pixels within ``radius`` px (Chebyshev) of a :func:`depth_edges` pixel."""
    edge = depth_edges(depth, jump).astype(np.uint8)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(edge, k) > 0


def plane_patch_noise(
    depth: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    patch: int = 8,
    threshold: float = 0.02,
) -> tuple[np.ndarray, np.ndarray]:
    """Residual RMS of local plane fits on the dominant plane.

    Args:
        depth: (H, W) metres; K: (3, 3); rng: the RANSAC draws.
        patch: block size in pixels (non-overlapping blocks).
        threshold: RANSAC inlier distance, metres (loose: the table need not be flat).

    Returns:
        ``(z, rms)``: (P,) mean depth and (P,) residual RMS in metres of each block whose pixels
        are all valid plane inliers (empty without a plane).
    """
    d = np.asarray(depth, np.float64)
    K = np.asarray(K, np.float64)
    pix = np.flatnonzero(d > 0)
    if len(pix) < 100:
        return np.zeros(0), np.zeros(0)
    fit = pix[rng.choice(len(pix), min(len(pix), 4096), replace=False)]
    plane = fit_dominant_plane(backproject_pixels(d, K, fit), threshold, rng)
    if plane is None:
        return np.zeros(0), np.zeros(0)
    pts = backproject_pixels(d, K, np.arange(d.size)).reshape(*d.shape, 3)
    inlier = (d > 0) & (np.abs(pts @ plane.normal + plane.offset) < threshold)
    H, W = d.shape
    Hb, Wb = H // patch, W // patch
    blocks = pts[: Hb * patch, : Wb * patch].reshape(Hb, patch, Wb, patch, 3)
    blocks = blocks.transpose(0, 2, 1, 3, 4).reshape(Hb * Wb, patch * patch, 3)
    ok = inlier[: Hb * patch, : Wb * patch].reshape(Hb, patch, Wb, patch).all(axis=(1, 3))
    blocks = blocks[ok.reshape(-1)]
    if len(blocks) == 0:
        return np.zeros(0), np.zeros(0)
    centred = blocks - blocks.mean(axis=1, keepdims=True)
    smallest = np.linalg.svd(centred, compute_uv=False)[:, -1]  # (P,) sqrt of residual SS
    return blocks[:, :, 2].mean(axis=1), smallest / np.sqrt(patch * patch)


def luminance(rgb: np.ndarray) -> np.ndarray:
    """(H, W) float luminance in [0, 1] (Rec. 601 weights) of an (H, W, 3) uint8 RGB image."""
    return np.asarray(rgb, np.float64) @ np.array([0.299, 0.587, 0.114]) / 255.0


def dark_bright_masks(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) bool masks of the darkest and the brightest quarter of the pixels by luminance
    (ties at the quartile go in)."""
    lum = luminance(rgb)
    lo, hi = np.quantile(lum, [0.25, 0.75])
    return lum <= lo, lum >= hi


def depth_stats(frames: list[tuple], seed: int = 0, radius: int = 3) -> DepthStats:
    """Statistics pooled over ``frames``: a list of ``(depth (H, W) metres, K (3, 3))`` or
    ``(depth, K, rgb (H, W, 3) uint8)``; the dark / bright shares need a colour image in every
    frame (else NaN)."""
    rng = np.random.default_rng(seed)
    n_pix = n_invalid = n_band = n_band_invalid = 0
    dark, bright = [0, 0], [0, 0]  # [invalid, all] away from edges
    with_rgb = bool(frames) and all(len(f) > 2 and f[2] is not None for f in frames)
    zs, rms = [], []
    for frame in frames:
        depth, K = frame[0], frame[1]
        d = np.asarray(depth, np.float64)
        invalid = ~(d > 0)
        band = edge_band(d, radius)
        n_pix += d.size
        n_invalid += int(invalid.sum())
        n_band += int(band.sum())
        n_band_invalid += int((band & invalid).sum())
        if with_rgb:
            for acc, mask in zip((dark, bright), dark_bright_masks(frame[2]), strict=True):
                sel = mask & ~band
                acc[0] += int((sel & invalid).sum())
                acc[1] += int(sel.sum())
        z, r = plane_patch_noise(d, K, rng)
        zs.append(z)
        rms.append(r)
    z_all, r_all = np.concatenate(zs), np.concatenate(rms)
    noise, count = {}, {}
    for lo, hi in DEPTH_BANDS:
        sel = (z_all >= lo) & (z_all < hi)
        count[(lo, hi)] = int(sel.sum())
        noise[(lo, hi)] = float(np.median(r_all[sel])) if sel.any() else float("nan")
    nan = float("nan")
    return DepthStats(
        invalid_fraction=n_invalid / max(n_pix, 1),
        invalid_near_edges=n_band_invalid / max(n_band, 1),
        plane_noise=noise,
        n_patches=count,
        invalid_dark=dark[0] / dark[1] if with_rgb and dark[1] else nan,
        invalid_bright=bright[0] / bright[1] if with_rgb and bright[1] else nan,
    )
