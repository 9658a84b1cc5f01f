"""Object-centred crops of ground-truth instances: the input of a per-instance (stage-2) network.

A crop is the set of depth points of one instance's visible mask, back-projected from the
full-resolution depth image of the split, **centred on the mean of all its segmented points**
(a reference that is known at test time from a segmentation and moves exactly with the object),
subsampled or padded to a fixed count ``N``, with each point's depth normal and colour, and the
targets of the crop: the K + 1 keypoints (centre last) in the crop's frame and each point's
object coordinates.

Frames and units: camera axes, metres. ``points = p_cam - centre``; ``kp = R kp_obj + t -
centre``, so the keypoint offsets of the project's convention are ``points[None] - kp[:, None]``
(``(K + 1, N, 3)``, point minus keypoint: a vote is ``point - offset``); ``obj_coords =
R^T (p_cam - t)`` (object frame). Colours are in [0, 1].

Segmentation errors like a first stage's (``seg_noise_px > 0``): the visible mask is eroded or
dilated by a random radius of up to ``seg_noise_px`` pixels before the points are taken, so
that dilated crops hold neighbouring pixels of other objects or of the background (flagged in
``fg``: False for points outside the true visible mask). Their targets are still the instance's.
"""

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from so3pose.data.bop_images import Frame, Instance
from so3pose.errors import So3poseError
from so3pose.geometry.camera import backproject_pixels
from so3pose.geometry.normals import normals_at_pixels

__all__ = ["Crop", "crop_pixels", "make_crop", "perturb_mask", "stack_crops"]

MIN_POINTS = 30
"""Fewest distinct segmented points a crop is made from (fewer: the instance is skipped)."""


@dataclass
class Crop:
    """One instance's object-centred crop (see the module docstring for frames).

    Attributes:
        points: (N, 3) float32 points minus ``centre``, metres, camera axes.
        normals: (N, 3) float32 unit depth normals (towards the camera) or zeros.
        rgb: (N, 3) float32 colours in [0, 1].
        fg: (N,) bool, True where the point lies in the instance's true visible mask.
        kp: (K + 1, 3) float32 keypoints (centre last) minus ``centre``, camera axes.
        obj_coords: (N, 3) float32 object-frame coordinates of the points, metres.
        centre: (3,) float64 mean of all segmented points (camera frame, metres).
        obj_id: BOP object id.
        R: (3, 3) float64 ground-truth rotation (object to camera).
        t: (3,) float64 ground-truth translation (metres).
        n_distinct: number of distinct segmented points the crop was drawn from.
    """

    points: np.ndarray
    normals: np.ndarray
    rgb: np.ndarray
    fg: np.ndarray
    kp: np.ndarray
    obj_coords: np.ndarray
    centre: np.ndarray
    obj_id: int
    R: np.ndarray
    t: np.ndarray
    n_distinct: int


def perturb_mask(mask: np.ndarray, radius: int) -> np.ndarray:
    """Dilate (``radius > 0``) or erode (``radius < 0``) a bool mask by ``|radius|`` pixels.

    The structuring element is the 3x3 cross iterated ``|radius|`` times (a diamond), as
    :func:`scipy.ndimage.binary_dilation` with ``iterations``; ``radius == 0`` returns a copy.
    """
    if radius == 0:
        return mask.copy()
    op = ndimage.binary_dilation if radius > 0 else ndimage.binary_erosion
    return op(mask, iterations=abs(int(radius)))


def crop_pixels(depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Flat indices ``v * W + u`` (ascending) of the mask's pixels with valid depth (> 0)."""
    if mask.shape != depth.shape:
        raise So3poseError(f"mask {mask.shape} and depth {depth.shape} differ in shape")
    return np.flatnonzero(mask.reshape(-1) & (np.nan_to_num(depth).reshape(-1) > 0))


def make_crop(
    frame: Frame,
    inst: Instance,
    kp_obj: np.ndarray,
    n_points: int,
    rng: np.random.Generator,
    seg_noise_px: int = 0,
    min_points: int = MIN_POINTS,
) -> Crop | None:
    """The object-centred crop of one ground-truth instance, or None with too few points.

    Args:
        frame: the frame (depth in metres, RGB uint8, intrinsics K).
        inst: one of its instances, with ``mask_visib`` loaded.
        kp_obj: (K + 1, 3) the object's keypoints and centre (last), object frame, metres.
        n_points: N. With more segmented points than N, N distinct ones are drawn; with fewer,
            all of them and random repeats up to N.
        rng: random generator (the draw, and the radius of the segmentation error).
        seg_noise_px: the mask is eroded / dilated by a radius uniform in
            ``[-seg_noise_px, seg_noise_px]`` pixels first (0: the true visible mask).
        min_points: fewest distinct segmented points (after the perturbation) to make a crop.

    Returns:
        The :class:`Crop`, or None when fewer than ``min_points`` pixels with depth remain.
    """
    if inst.mask_visib is None:
        raise So3poseError(f"instance of object {inst.obj_id}: no visible mask loaded")
    if n_points < 1:
        raise So3poseError(f"n_points must be >= 1, got {n_points}")
    true_mask = inst.mask_visib.astype(bool)
    mask = true_mask
    if seg_noise_px > 0:
        mask = perturb_mask(true_mask, int(rng.integers(-seg_noise_px, seg_noise_px + 1)))
    pix = crop_pixels(frame.depth, mask)
    if len(pix) < max(min_points, 1):
        return None
    pts_all = backproject_pixels(frame.depth, frame.K, pix)
    centre = pts_all.mean(0)
    if len(pix) >= n_points:
        pick = rng.choice(len(pix), n_points, replace=False)
    else:
        pick = np.concatenate([np.arange(len(pix)), rng.integers(0, len(pix), n_points - len(pix))])
    sel = pix[pick]
    p_cam = pts_all[pick]
    rgb = frame.rgb.reshape(-1, 3)[sel].astype(np.float32) / 255.0
    return Crop(
        points=(p_cam - centre).astype(np.float32),
        normals=normals_at_pixels(frame.depth, frame.K, sel).astype(np.float32),
        rgb=rgb,
        fg=true_mask.reshape(-1)[sel],
        kp=(kp_obj @ inst.R.T + inst.t - centre).astype(np.float32),
        obj_coords=((p_cam - inst.t) @ inst.R).astype(np.float32),
        centre=centre,
        obj_id=int(inst.obj_id),
        R=np.asarray(inst.R, np.float64),
        t=np.asarray(inst.t, np.float64),
        n_distinct=len(pix),
    )


def stack_crops(crops: list[Crop]) -> dict[str, np.ndarray]:
    """Stack crops of one N into arrays (``np.savez``-able): each field gets a leading axis."""
    if not crops:
        raise So3poseError("stack_crops: no crops")
    names = Crop.__dataclass_fields__
    return {k: np.stack([np.asarray(getattr(c, k)) for c in crops]) for k in names}
