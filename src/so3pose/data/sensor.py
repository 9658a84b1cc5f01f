"""Depth as a structured-light RGB-D sensor (Kinect v1, Asus Xtion) returns it, from a clean depth.

:func:`structured_light_depth` turns a rendered depth image into one with the sensor's
characteristic losses and noise, in image space (so it applies to any renderer's depth):

1. **Projector shadow.** The IR projector sits ``projector_x`` metres beside the camera
   (+x: to the right in the image). A surface point the projector cannot see gets no pattern and
   no depth. With the projector on the x axis, a pixel's projector column is
   ``u_p = u + 0.5 - f b / z`` on the same row; a point is hidden from the projector exactly
   when a pixel on its projector side covers its projector column, found by one running minimum
   (or maximum) per row.
2. **Registration shadow.** Depth registered to the colour camera loses what the IR camera (at
   ``depth_camera_x``, the other side) cannot see, by the same test.
3. **Edges and grazing angles.** Pixels near depth edges are lost with a probability falling
   off with the distance to the edge (``edge_dropout`` at the edge, ``edge_decay`` px scale), and
   surfaces seen at more than ``grazing_deg`` from the viewing ray return nothing.
4. **Axial noise**, spatially correlated as block matching makes it: a Gaussian random field of
   correlation length ``noise_corr_px`` pixels with the per-pixel std of Nguyen et al. (2012),
   ``sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2`` m, times ``noise_scale``.
5. **Quantisation** to ``quantum`` metres, as the sensor's driver stores depth (1 mm).
6. **Dark surfaces.** Given the colour image's luminance, a pixel darker than ``dark_level``
   loses its depth with a probability rising linearly to ``dark_dropout`` at black, in smooth
   blobs (a pattern the IR camera cannot see on an absorbing surface is lost over patches, not
   single pixels).
7. **Shiny surfaces, range.** Smooth blobs covering a random share of the image
   (``dropout_area``) and everything beyond ``max_range`` return nothing.

The defaults are fitted so that renders match the statistics of real Xtion frames of YCB-V
objects on a table (``benchmarks/realism.py``; the table is in docs/renders.md).

Depth is (H, W) float metres, 0 = missing; K (3, 3).
"""

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from so3pose.errors import So3poseError
from so3pose.geometry import normals_from_depth, pixel_rays

__all__ = ["SensorModel", "projector_shadow", "structured_light_depth"]


@dataclass(frozen=True)
class SensorModel:
    """Parameters of :func:`structured_light_depth` (metres, pixels, degrees)."""

    projector_x: float = 0.049
    """Projector position on the x axis of the output camera, m; 0: no projector shadow.
    Kinect v1 / Xtion: 7.5 cm right of the IR camera, which sits 2.6 cm left of the colour
    camera that registered depth (YCB-V, LineMOD) is expressed in: 4.9 cm."""
    depth_camera_x: float = -0.026
    """IR camera position on the output camera's x axis, m (0: depth not registered to colour,
    the output camera is the IR camera): points it cannot see get no depth either."""
    edge_dropout: float = 0.9
    """Probability of losing a pixel at a depth edge."""
    edge_decay: float = 1.5
    """Pixels: the loss probability falls as ``exp(-distance / edge_decay)`` from the edge."""
    grazing_deg: float = 80.0
    """Surfaces seen at a larger angle between normal and viewing ray return no depth."""
    noise_scale: float = 1.0
    """Multiplier of the Nguyen et al. axial noise std."""
    noise_corr_px: float = 3.0
    """Correlation length (Gaussian sigma, px) of the axial noise field; 0: white noise."""
    quantum: float = 0.001
    """Depth quantisation step, m (0: none)."""
    dropout_area: tuple[float, float] = (0.0, 0.05)
    """Share of the image lost in smooth blobs (dark, shiny or IR-absorbing surfaces), drawn
    uniformly in this range per image."""
    dropout_blob_px: float = 8.0
    """Size (Gaussian sigma of the field, px) of those blobs and of the dark-surface ones."""
    dark_level: float = 0.3
    """Luminance (0-1) below which dark surfaces start to lose depth."""
    dark_dropout: float = 0.6
    """Probability of losing a black pixel's depth (linear in the luminance up to
    ``dark_level``); 0: colour does not matter."""
    max_range: float = 3.5
    """Surfaces farther than this (m) return nothing."""

    def check(self) -> None:
        if not 0 <= self.edge_dropout <= 1:
            raise So3poseError(f"edge_dropout must be in [0, 1], got {self.edge_dropout}")
        if self.edge_decay <= 0 or self.noise_scale < 0 or self.noise_corr_px < 0:
            raise So3poseError("edge_decay must be > 0, noise_scale and noise_corr_px >= 0")
        if not 0 < self.grazing_deg <= 90 or self.quantum < 0:
            raise So3poseError("grazing_deg must be in (0, 90], quantum >= 0")
        lo, hi = self.dropout_area
        if not 0 <= lo <= hi < 1 or self.dropout_blob_px <= 0 or self.max_range <= 0:
            raise So3poseError("dropout_area must satisfy 0 <= lo <= hi < 1; blob size, range > 0")
        if not 0 <= self.dark_dropout <= 1 or not 0 < self.dark_level <= 1:
            raise So3poseError("dark_dropout must be in [0, 1] and dark_level in (0, 1]")


def projector_shadow(depth: np.ndarray, K: np.ndarray, baseline: float) -> np.ndarray:
    """(H, W) bool: valid pixels whose surface point a projector at ``(baseline, 0, 0)`` cannot see.

    Args:
        depth: (H, W) metres (0 = missing); K: (3, 3) with zero skew; baseline: metres along the
            camera's x axis (> 0: right of the camera in the image, shadows fall left of near
            objects; < 0: the mirror image; 0: no shadow).

    >>> d = np.full((1, 12), 2.0); d[0, 6:9] = 1.0     # a near object at columns 6-8
    >>> K = np.array([[8.0, 0, 6], [0, 8.0, 0.5], [0, 0, 1]])
    >>> projector_shadow(d, K, 0.5).astype(int)        # f b (1/1 - 1/2) = 2 px left of it
    array([[0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0]])
    """
    d = np.asarray(depth, np.float64)
    if baseline == 0:
        return np.zeros(d.shape, bool)
    valid = d > 0
    H, W = d.shape
    u = np.arange(W) + 0.5
    with np.errstate(divide="ignore"):
        disparity = np.where(valid, K[0, 0] * baseline / np.where(valid, d, 1.0), 0.0)
    up = u[None, :] - disparity
    # pixel u' covers the projector interval [up(u') - 0.5, up(u') + 0.5); the centre of pixel u
    # is hidden when a pixel on the projector's side covers its projector column
    if baseline > 0:  # occluders lie to the right: running minimum of left ends from the right
        left_end = np.where(valid, up - 0.5, np.inf)
        nxt = np.minimum.accumulate(left_end[:, ::-1], axis=1)[:, ::-1]
        right = np.concatenate([nxt[:, 1:], np.full((H, 1), np.inf)], axis=1)
        return valid & (up > right)
    right_end = np.where(valid, up + 0.5, -np.inf)
    prv = np.maximum.accumulate(right_end, axis=1)
    left = np.concatenate([np.full((H, 1), -np.inf), prv[:, :-1]], axis=1)
    return valid & (up < left)


def _edge_distance(depth: np.ndarray) -> np.ndarray:
    """(H, W) distance in pixels to the nearest depth-edge pixel (inf without edges)."""
    from so3pose.data.depth_stats import depth_edges

    edges = depth_edges(depth)
    if not edges.any():
        return np.full(depth.shape, np.inf)
    return ndimage.distance_transform_edt(~edges)


def _correlated_noise(shape: tuple[int, int], corr_px: float, rng: np.random.Generator):
    """Unit-variance Gaussian random field with a Gaussian correlation of ``corr_px`` pixels."""
    white = rng.standard_normal(shape).astype(np.float32)
    if corr_px <= 0:
        return white
    field = cv2.GaussianBlur(white, (0, 0), sigmaX=corr_px)
    # a Gaussian blur of white noise has variance 1 / (4 pi sigma^2) away from the borders
    return field * np.float32(np.sqrt(4.0 * np.pi) * corr_px)


def _uniform_field(shape: tuple[int, int], corr_px: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth random field with uniform marginals on [0, 1): thresholding it at p keeps
    a share p of any region, in blobs of about ``corr_px`` pixels."""
    field = _correlated_noise(shape, corr_px, rng).ravel()
    ranks = np.empty(field.size)
    ranks[np.argsort(field, kind="stable")] = np.arange(field.size)
    return (ranks / field.size).reshape(shape)


def structured_light_depth(
    depth: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    model: SensorModel = SensorModel(),
    luminance: np.ndarray | None = None,
) -> np.ndarray:
    """The depth a structured-light sensor would return for the clean ``depth``.

    Args:
        depth: (H, W) clean depth, metres, 0 = missing.
        K: (3, 3) intrinsics of the depth image.
        rng: random generator (dropouts and noise).
        model: the sensor's parameters.
        luminance: (H, W) luminance in [0, 1] of the registered colour image, for the losses on
            dark surfaces (step 6; None: none, and the same draws as before that step existed).

    Returns:
        (H, W) float32 metres, 0 where the sensor returns nothing (see the module docstring).
    """
    model.check()
    d = np.asarray(depth, np.float64)
    if d.ndim != 2:
        raise So3poseError(f"depth: expected (H, W), got {d.shape}")
    K = np.asarray(K, np.float64)
    valid = d > 0
    lost = projector_shadow(d, K, model.projector_x)
    lost |= projector_shadow(d, K, model.depth_camera_x)
    if model.edge_dropout > 0:
        p_edge = model.edge_dropout * np.exp(-_edge_distance(d) / model.edge_decay)
        lost |= rng.random(d.shape) < p_edge
    if model.grazing_deg < 90:
        n = normals_from_depth(d.astype(np.float32), K)
        ray = pixel_rays(d.shape[0], d.shape[1], K)
        ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
        cos = np.abs((n * ray).sum(-1))
        has_normal = np.linalg.norm(n, axis=-1) > 0.5
        lost |= has_normal & (cos < np.cos(np.radians(model.grazing_deg)))
    if luminance is not None and model.dark_dropout > 0:
        lum = np.asarray(luminance, np.float64)
        if lum.shape != d.shape:
            raise So3poseError(f"luminance: expected {d.shape}, got {lum.shape}")
        p_dark = model.dark_dropout * np.clip(1.0 - lum / model.dark_level, 0.0, 1.0)
        lost |= _uniform_field(d.shape, model.dropout_blob_px, rng) < p_dark
    area = rng.uniform(*model.dropout_area)
    if area > 0:
        field = _correlated_noise(d.shape, model.dropout_blob_px, rng)
        lost |= field > np.quantile(field, 1.0 - area)
    lost |= d > model.max_range
    sigma = model.noise_scale * (0.0012 + 0.0019 * (d - 0.4) ** 2)
    out = d + sigma * _correlated_noise(d.shape, model.noise_corr_px, rng)
    if model.quantum > 0:
        out = np.round(out / model.quantum) * model.quantum
    out[lost | ~valid | (out <= 0)] = 0.0
    return out.astype(np.float32)
