"""Training samples: point sampling from depth and the FFB6D per-point targets (DESIGN §3).

Points: every valid depth pixel is back-projected (pixel centre ray, ``so3pose.geometry``);
``n_points`` of them are kept at random without replacement, or all of them repeated in a random
order up to ``n_points`` when there are fewer (padding by repetition). A frame with fewer than
``MIN_VALID_POINTS`` (400) valid pixels raises :class:`TooFewPoints`. Each point keeps its normal
(estimated from the depth image, :func:`so3pose.geometry.normals_at_pixels`: computed at the
sampled pixels only, equal to the full-image ``normals_from_depth`` there) and its pixel index.

Targets (FFB6D convention): a point whose pixel is in the visible mask of a GT instance of an
object in ``obj_ids`` gets the label ``obj_ids.index(obj_id) + 1`` (0 = background, also for
objects not in ``obj_ids``), and the offsets ``kp_ofst[k, p] = p - (R kp_k + t)``,
``ctr_ofst[0, p] = p - (R ctr + t)`` to the keypoints of its own instance; offsets are 0 on
background. Votes are recovered as ``p - offset``.

Support plane: with ``drop_plane`` the dominant plane of the frame (the table) is found by RANSAC
(:func:`so3pose.geometry.plane.fit_dominant_plane` on a random subset of the valid pixels) and
its pixels within ``PLANE_THRESHOLD`` of it are left out before the ``n_points`` are drawn, so
that the points fall on the objects: on 640x480 LM-O renders the table holds a median 89 % of
the valid pixels, and a uniform draw of 1024 points misses one target in ten. The plane is
dropped only when it holds at least ``MIN_PLANE_FRACTION`` of the valid pixels and at least
``min_points`` pixels stay; otherwise every valid pixel is kept. Training and inference use the
same rule (``TrainConfig.drop_plane``, stored with the run).

Image scale: with ``image_scale != 1`` only the RGB image is resized (``cv2.INTER_AREA``) and K
scaled to match it; points, normals and labels still come from the full-resolution depth and
masks (exact geometry), and ``pix_idx`` indexes the *resized* RGB image: a point of full-res
pixel (u, v) maps to the resized pixel containing its pixel centre, ``floor((u + 0.5) sx)``.
"""

from typing import Any

import cv2
import numpy as np

from so3pose.errors import So3poseError
from so3pose.geometry import backproject_depth, backproject_pixels, normals_at_pixels
from so3pose.geometry.plane import Plane, fit_dominant_plane

MIN_VALID_POINTS = 400
PLANE_THRESHOLD = 0.01
"""Pixels within this distance (metres) of the support plane are dropped with ``drop_plane``:
above the sensor noise of the table at 1.5 m, and 1 cm of the objects' feet."""
MIN_PLANE_FRACTION = 0.3
"""The dominant plane is dropped only when it holds at least this share of the valid pixels."""


class TooFewPoints(So3poseError):
    """A frame has fewer valid depth pixels than the minimum; training skips and counts it."""


def choose_indices(n_valid: int, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """Random indices into ``n_valid`` items: without replacement, padded by repetition.

    Returns:
        (n_points,) int64; a random subset when ``n_valid >= n_points``, otherwise a random
        permutation of all ``n_valid`` repeated (wrapped) up to ``n_points``.
    """
    if n_valid <= 0:
        raise TooFewPoints("no valid points to sample")
    if n_valid >= n_points:
        return rng.choice(n_valid, size=n_points, replace=False).astype(np.int64)
    perm = rng.permutation(n_valid).astype(np.int64)
    return np.resize(perm, n_points)


def _morton_codes(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Z-order (Morton) codes of pixel coordinates (< 2**16 each): bits of u and v interleaved."""

    def spread(x: np.ndarray) -> np.ndarray:
        x = x.astype(np.uint64) & np.uint64(0xFFFF)
        for shift, mask in ((8, 0x00FF00FF), (4, 0x0F0F0F0F), (2, 0x33333333), (1, 0x55555555)):
            x = (x | (x << np.uint64(shift))) & np.uint64(mask)
        return x

    return spread(u) | (spread(v) << np.uint64(1))


def choose_evenly(pix: np.ndarray, W: int, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices into ``pix`` (M,) spread evenly over the image: systematic sampling on a Z-order.

    The pixels are ordered along the Z-order curve of their (u, v) and every (M / n)-th one is
    taken from a random start, so each pixel is chosen with the same probability n / M as in a
    uniform draw, but every compact image region of m pixels gets m n / M points up to about
    one (a uniform draw scatters that count binomially: a region worth 4 points gets none with
    probability 2 %). The chosen indices are returned in random order, so consecutive slices are
    still random subsets (``Estimator`` runs passes over slices). With ``M < n`` all pixels are
    repeated as in :func:`choose_indices`.

    Returns:
        (n_points,) int64 indices into ``pix``.
    """
    m = len(pix)
    if m < n_points:
        return choose_indices(m, n_points, rng)
    v, u = np.divmod(pix, W)
    order = np.argsort(_morton_codes(u, v), kind="stable")
    step = m / n_points
    pos = np.floor(rng.uniform(0.0, step) + step * np.arange(n_points)).astype(np.int64)
    return rng.permutation(order[np.minimum(pos, m - 1)]).astype(np.int64)


def scaled_size(H: int, W: int, image_scale: float) -> tuple[int, int]:
    """Size ``(H', W')`` of an image resized by ``image_scale`` (rounded, at least 1)."""
    if not image_scale > 0:
        raise So3poseError(f"image_scale must be positive, got {image_scale}")
    return max(1, round(H * image_scale)), max(1, round(W * image_scale))


def scale_intrinsics(K: np.ndarray, H: int, W: int, image_scale: float) -> np.ndarray:
    """K of the image resized to :func:`scaled_size`: rows 0/1 times ``W'/W`` and ``H'/H``.

    With pixel (u, v) covering [u, u+1) x [v, v+1), image coordinates scale exactly by the size
    ratio, so ``fx, cx`` scale by ``W'/W`` and ``fy, cy`` by ``H'/H``.
    """
    H2, W2 = scaled_size(H, W, image_scale)
    S = np.diag([W2 / W, H2 / H, 1.0])
    return S @ np.asarray(K, dtype=np.float64)


def resize_rgb(rgb: np.ndarray, image_scale: float) -> np.ndarray:
    """RGB resized to :func:`scaled_size` with area interpolation (identity at scale 1)."""
    H, W = rgb.shape[:2]
    H2, W2 = scaled_size(H, W, image_scale)
    if (H2, W2) == (H, W):
        return rgb
    return cv2.resize(rgb, (W2, H2), interpolation=cv2.INTER_AREA)


def scale_pixel_index(pix: np.ndarray, H: int, W: int, image_scale: float) -> np.ndarray:
    """Map flat full-res pixel indices to the resized image's pixel holding their centre."""
    H2, W2 = scaled_size(H, W, image_scale)
    if (H2, W2) == (H, W):
        return pix
    v, u = np.divmod(pix, W)
    u2 = np.minimum(np.floor((u + 0.5) * (W2 / W)).astype(np.int64), W2 - 1)
    v2 = np.minimum(np.floor((v + 0.5) * (H2 / H)).astype(np.int64), H2 - 1)
    return v2 * W2 + u2


def plane_distance_image(depth: np.ndarray, K: np.ndarray, plane: Plane) -> np.ndarray:
    """Signed distances (H, W) float32, metres, of every pixel's back-projected point to ``plane``.

    Equal to ``plane_distances(backproject_pixels(depth, K, pix), plane)`` at each pixel, computed
    without forming the points: ``z (n . ray(u, v)) + d``, where ``n . ray`` of the pixel-centre
    ray is a sum of a row term and a column term. Pixels without depth get ``d``.
    """
    H, W = depth.shape
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    n = plane.normal
    y = (np.arange(H) + 0.5 - cy) / fy
    row = (n[1] - n[0] * s / fx) * y + n[2]  # (H,)
    col = n[0] * (np.arange(W) + 0.5 - cx) / fx  # (W,)
    ray = (row[:, None] + col[None, :]).astype(np.float32)
    return depth.astype(np.float32, copy=False) * ray + np.float32(plane.offset)


def split_off_plane(
    depth: np.ndarray,
    K: np.ndarray,
    pix: np.ndarray,
    rng: np.random.Generator,
    min_keep: int = MIN_VALID_POINTS,
    threshold: float = PLANE_THRESHOLD,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The valid pixels ``pix`` (M,) off the frame's dominant plane, and the plane's pixels.

    Args:
        depth: (H, W) depth in metres; K: (3, 3); pix: (M,) increasing flat indices of the
            valid pixels of ``depth``.

    Returns:
        ``(kept, on_plane)``: (M',) int64 flat pixel indices, a subset of ``pix`` in the same
        order, those farther than ``threshold`` from the RANSAC plane; and (H, W) bool, the
        valid pixels left out for being on it. ``(pix, None)`` when the plane holds under
        ``MIN_PLANE_FRACTION`` of them or fewer than ``min_keep`` would stay.
    """
    K = np.asarray(K, np.float64)
    n_fit = min(len(pix), 2048)
    fit_pix = pix[rng.choice(len(pix), n_fit, replace=False)] if len(pix) > n_fit else pix
    plane = fit_dominant_plane(backproject_pixels(depth, K, fit_pix), threshold, rng)
    if plane is None or plane.inlier_fraction < MIN_PLANE_FRACTION:
        return pix, None
    far = np.abs(plane_distance_image(depth, K, plane)).reshape(-1) >= threshold
    valid = np.zeros(depth.size, dtype=bool)
    valid[pix] = True
    kept = np.flatnonzero(far & valid)
    if len(kept) < min_keep or len(kept) > (1.0 - MIN_PLANE_FRACTION) * len(pix):
        return pix, None
    return kept, (valid & ~far).reshape(depth.shape)


def sample_points(
    depth: np.ndarray,
    K: np.ndarray,
    n_points: int,
    rng: np.random.Generator,
    min_points: int = MIN_VALID_POINTS,
    image_scale: float = 1.0,
    drop_plane: bool = False,
) -> dict[str, Any]:
    """Sample ``n_points`` camera-frame points with normals from a depth image.

    Args:
        depth: (H, W) depth (z) in metres, 0 = missing.
        K: (3, 3) intrinsics of the depth image.
        n_points: number of points N.
        rng: random generator (the choice of points).
        min_points: fewer valid pixels than this raise :class:`TooFewPoints`.
        image_scale: scale of the RGB image the ``pix_idx`` refer to (see the module doc).
        drop_plane: leave the pixels of the dominant plane out (see the module doc).

    Returns:
        dict with ``points`` (N, 3) float64 camera frame, metres; ``normals`` (N, 3) float32
        unit normals towards the camera (0 where none could be estimated); ``pix_full`` (N,)
        int64 flat index ``v * W + u`` into the depth image; ``pix_idx`` (N,) int64 flat index
        into the (resized) RGB image; ``n_valid`` number of valid depth pixels; ``n_kept`` the
        number of pixels the points were drawn from (``n_valid`` less the plane's);
        ``plane_mask`` (H, W) bool, the plane's pixels left out (None: none were).
    """
    if n_points < 1:
        raise So3poseError(f"n_points must be positive, got {n_points}")
    d = np.asarray(depth)
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
        backproject_depth(depth, K)  # raises the geometry module's one-line error
    pix = np.flatnonzero(np.isfinite(d) & (d > 0))  # the pixels backproject_depth keeps
    if len(pix) < min_points:
        raise TooFewPoints(f"only {len(pix)} valid depth points (fewer than {min_points})")
    n_valid = len(pix)
    H, W = d.shape
    on_plane = None
    if drop_plane:
        pix, on_plane = split_off_plane(d, K, pix, rng, min_keep=min_points)
        sel = choose_evenly(pix, W, n_points, rng)
    else:
        sel = choose_indices(len(pix), n_points, rng)
    pix_full = pix[sel].astype(np.int64)
    # Only the sampled pixels are back-projected and get normals (same values as the
    # full-image functions, a fraction of their cost at 640x480).
    return {
        "points": backproject_pixels(d, K, pix_full),
        "normals": normals_at_pixels(d, K, pix_full),
        "pix_full": pix_full,
        "pix_idx": scale_pixel_index(pix_full, H, W, image_scale),
        "n_valid": n_valid,
        "n_kept": len(pix),
        "plane_mask": on_plane,
    }


def build_targets(
    points: np.ndarray,
    pix_full: np.ndarray,
    instances: list[Any],
    obj_ids: list[int],
    keypoints: dict[int, dict[str, np.ndarray]],
) -> dict[str, np.ndarray]:
    """Per-point labels and FFB6D keypoint/centre offsets.

    Args:
        points: (N, 3) camera-frame points, metres.
        pix_full: (N,) flat indices of the points' pixels in the masks' image.
        instances: GT instances (``bop_images.Instance``: obj_id, R, t, mask_visib (H, W) bool);
            an instance of an object in ``obj_ids`` must have its mask. When visible masks
            overlap (they should not), the first instance in the list wins.
        obj_ids: the object ids of the classes: class ``c = obj_ids.index(obj_id) + 1``.
        keypoints: ``{obj_id: {"kp": (K, 3), "ctr": (3,)}}`` metres, object frame.

    Returns:
        dict with ``labels`` (N,) int64, ``kp_ofst`` (K, N, 3) float64, ``ctr_ofst`` (1, N, 3)
        float64 (metres, camera frame, 0 on background) and ``inst_idx`` (N,) int64, the index
        in ``instances`` of each point's instance (-1 on background).
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    cls_of = {int(o): c + 1 for c, o in enumerate(obj_ids)}
    if not obj_ids:
        raise So3poseError("obj_ids is empty")
    n_kp = len(next(iter(keypoints.values()))["kp"]) if keypoints else 0
    labels = np.zeros(n, dtype=np.int64)
    inst_idx = np.full(n, -1, dtype=np.int64)
    kp_ofst = np.zeros((n_kp, n, 3), dtype=np.float64)
    ctr_ofst = np.zeros((1, n, 3), dtype=np.float64)
    for j, inst in enumerate(instances):
        c = cls_of.get(int(inst.obj_id))
        if c is None:
            continue  # not a class of this model: background
        if inst.obj_id not in keypoints:
            raise So3poseError(f"object {inst.obj_id} has no keypoints (missing from the models?)")
        if inst.mask_visib is None:
            raise So3poseError(f"object {inst.obj_id}: visible mask needed for the targets")
        hit = np.asarray(inst.mask_visib).reshape(-1)[pix_full] & (inst_idx < 0)
        if not hit.any():
            continue
        labels[hit] = c
        inst_idx[hit] = j
        kp = np.asarray(keypoints[inst.obj_id]["kp"], dtype=np.float64)
        if len(kp) != n_kp:
            raise So3poseError(f"object {inst.obj_id} has {len(kp)} keypoints, expected {n_kp}")
        ctr = np.asarray(keypoints[inst.obj_id]["ctr"], dtype=np.float64)
        R, t = np.asarray(inst.R, dtype=np.float64), np.asarray(inst.t, dtype=np.float64)
        p = points[hit]
        kp_ofst[:, hit] = p[None] - (kp @ R.T + t)[:, None]
        ctr_ofst[0, hit] = p - (R @ ctr + t)
    return {"labels": labels, "kp_ofst": kp_ofst, "ctr_ofst": ctr_ofst, "inst_idx": inst_idx}
