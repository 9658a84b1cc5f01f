"""Torch ``Dataset`` of training samples over BOP splits, and the ``collate`` producing a Batch.

``PoseDataset(splits, obj_ids, keypoints, n_points)`` concatenates the frames of several
:class:`~so3pose.data.bop_images.BopSplit`; item ``i`` reads its frame from disk, optionally
degrades it (``augment``: ``so3pose.data.augment.degrade``) and fills depth holes
(``depth_fill``), samples points and builds the targets (``so3pose.data.sampling``). A frame that
cannot be used (missing or corrupt file, all-zero depth, fewer than 400 valid points) gives
``None``: :func:`collate` drops it and reports the count as ``batch["n_skipped"]``, so a bad
frame never stops training. The dataset also counts skips in its own process
(``dataset.n_skipped``, ``dataset.skipped``: DataLoader workers count in their own copies).

Randomness: item ``i`` uses ``np.random.default_rng([seed, epoch, i])``, deterministic for a
given ``seed``, epoch and index, and different across epochs once :meth:`PoseDataset.set_epoch`
is called (before creating each epoch's DataLoader iterator). Worker-process safe: no open
files are held; everything is read inside ``__getitem__``.

Batch dict (DESIGN §6, torch tensors, B = number of kept samples):
    ``rgb (B,3,H,W) float32`` in [0, 1]; ``points (B,N,3) float32`` camera frame, metres (not
    centred); ``normals (B,N,3) float32``; ``pix_idx (B,N) int64`` flat index into H*W of ``rgb``;
    ``labels (B,N) int64`` (0 background, c = obj_ids.index(obj_id) + 1);
    ``kp_ofst (B,K,N,3) float32``, ``ctr_ofst (B,1,N,3) float32`` (``p - (R kp + t)``, metres);
    ``K (B,3,3) float64`` (of ``rgb``); ``scene_id (B,)``, ``im_id (B,)`` int64;
    ``gt``: list (len B) of lists of ``bop.GTInstance``; ``n_skipped`` int; ``batch_size`` int (B).
    With ``with_depth`` also ``depth (B,H0,W0) float32`` metres, ``K_depth (B,3,3) float64`` and
    ``plane_mask (B,H0,W0) bool``: the depth pixels of the plane the sampling left out
    (``drop_plane``), background for whatever labels depth pixels from the sampled points.
"""

import bisect
import dataclasses
import logging
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from so3pose.data import bop
from so3pose.data.bop_images import BopSplit, Frame
from so3pose.data.sampling import (
    MIN_VALID_POINTS,
    build_targets,
    resize_rgb,
    sample_points,
    scale_intrinsics,
)
from so3pose.errors import So3poseError

log = logging.getLogger(__name__)
MAX_LOGGED_SKIPS = 20


def make_sample(
    frame: Frame,
    obj_ids: list[int],
    keypoints: dict[int, dict[str, np.ndarray]],
    n_points: int,
    rng: np.random.Generator,
    image_scale: float = 1.0,
    min_points: int = MIN_VALID_POINTS,
    drop_plane: bool = False,
    with_plane_mask: bool = False,
) -> dict[str, Any]:
    """One training sample (torch tensors, no batch dim) from a frame.

    ``drop_plane``: draw the points off the frame's dominant plane (``so3pose.data.sampling``).
    ``with_plane_mask``: add ``plane_mask (H, W)`` bool, the depth pixels of the plane left out
    (all False when none were): whatever labels depth pixels from the sampled points (stage 2,
    the search) must call them background, as no sampled point stands for them.

    Returns:
        dict with ``rgb (3,H',W')``, ``points (N,3)``, ``normals (N,3)``, ``pix_idx (N,)``,
        ``labels (N,)``, ``kp_ofst (K,N,3)``, ``ctr_ofst (1,N,3)``, ``K (3,3)`` (of the resized
        RGB), ``scene_id``, ``im_id`` (ints) and ``gt`` (list of ``bop.GTInstance``).

    Raises:
        TooFewPoints: fewer than ``min_points`` valid depth pixels.
    """
    s = sample_points(frame.depth, frame.K, n_points, rng, min_points, image_scale, drop_plane)
    tg = build_targets(s["points"], s["pix_full"], frame.instances, obj_ids, keypoints)
    H, W = frame.depth.shape
    rgb = resize_rgb(frame.rgb, image_scale)
    sample = {
        "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float() / 255.0,
        "points": torch.from_numpy(s["points"].astype(np.float32)),
        "normals": torch.from_numpy(np.ascontiguousarray(s["normals"], dtype=np.float32)),
        "pix_idx": torch.from_numpy(s["pix_idx"].astype(np.int64)),
        "labels": torch.from_numpy(tg["labels"]),
        "kp_ofst": torch.from_numpy(tg["kp_ofst"].astype(np.float32)),
        "ctr_ofst": torch.from_numpy(tg["ctr_ofst"].astype(np.float32)),
        "K": torch.from_numpy(scale_intrinsics(frame.K, H, W, image_scale)),
        "scene_id": frame.scene_id,
        "im_id": frame.im_id,
        "gt": [bop.GTInstance(obj_id=x.obj_id, R=x.R, t=x.t) for x in frame.instances],
    }
    if with_plane_mask:
        mask = s["plane_mask"] if s["plane_mask"] is not None else np.zeros((H, W), bool)
        sample["plane_mask"] = torch.from_numpy(np.ascontiguousarray(mask))
    return sample


def depth_entries(depth: np.ndarray, K: np.ndarray) -> dict[str, torch.Tensor]:
    """``depth (H, W)`` float32 metres and ``K_depth (3, 3)`` float64 entries of a sample."""
    return {
        "depth": torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)),
        "K_depth": torch.from_numpy(np.asarray(K, dtype=np.float64).copy()),
    }


def check_max_depth(max_depth: float | None) -> float | None:
    """``max_depth`` as a float (None stays None); a one-line error unless positive."""
    if max_depth is None:
        return None
    if not max_depth > 0 or not np.isfinite(max_depth):
        raise So3poseError(f"--max-depth {max_depth}: must be a positive number of metres")
    return float(max_depth)


def beyond_missing(depth: np.ndarray, max_depth: float | None) -> np.ndarray:
    """``depth (H, W)`` metres with the pixels farther than ``max_depth`` set to 0 (missing);
    ``depth`` itself when ``max_depth`` is None."""
    if max_depth is None:
        return depth
    return np.where(depth > max_depth, 0, depth).astype(depth.dtype, copy=False)


class PoseDataset(Dataset):
    """Training samples over one or more BOP splits.

    Args:
        splits: the splits, concatenated in order.
        obj_ids: object ids of the classes (class ``c = obj_ids.index(obj_id) + 1``); instances
            of other objects are background.
        keypoints: ``{obj_id: {"kp": (K, 3), "ctr": (3,)}}`` metres, object frame, for every id
            in ``obj_ids`` (see ``so3pose.keypoints.load_or_compute_keypoints``).
        n_points: points per sample N (12800 full, fewer for small models).
        augment: apply ``augment.degrade`` (colour jitter, blur, depth noise and holes) before
            sampling; one bool for all splits or one per split (e.g. only synthetic ones).
        rgb_dropout: on augmented splits, the probability that a frame's colour image becomes
            flat grey (128); drawn from its own generator, so 0 leaves every draw unchanged.
        grey: every frame's colour image becomes that flat grey, on every split (evaluating a
            model on depth alone, as trained with ``rgb_dropout=1``).
        seed: base seed of the per-item random generators.
        image_scale: resize the RGB image by this factor (K scaled with it); points and labels
            still come from the full-resolution depth (see ``so3pose.data.sampling``).
        depth_fill: fill depth holes first (``so3pose.data.depth_fill.fill_depth``); one bool
            or one per split.
        min_points: frames with fewer valid depth pixels are skipped.
        drop_plane: draw the points off each frame's dominant plane (the table; see
            ``so3pose.data.sampling``).
        max_depth: depth beyond this (metres) counts as missing, before sampling (None: all).
        with_depth: also return the depth image (``depth (H, W)`` metres and ``K_depth``),
            which the model-based pose search needs (``so3pose.pose``, ``search=True``).
        targets: build the labels and offsets from the visible masks. False (evaluating the
            network, which needs no masks): they are zero, as for a frame without instances,
            and ``gt`` still holds the ground-truth poses.

    Raises:
        So3poseError: an id of ``obj_ids`` without keypoints, or keypoint sets of unequal size.
    """

    def __init__(
        self,
        splits: list[BopSplit],
        obj_ids: list[int],
        keypoints: dict[int, dict[str, np.ndarray]],
        n_points: int,
        augment: bool | list[bool] = False,
        seed: int = 0,
        image_scale: float = 1.0,
        depth_fill: bool | list[bool] = False,
        min_points: int = MIN_VALID_POINTS,
        with_depth: bool = False,
        drop_plane: bool = False,
        targets: bool = True,
        rgb_dropout: float = 0.0,
        max_depth: float | None = None,
        grey: bool = False,
    ) -> None:
        if not obj_ids:
            raise So3poseError("PoseDataset: obj_ids is empty")
        missing = [o for o in obj_ids if o not in keypoints]
        if missing:
            raise So3poseError(f"object {missing[0]} has no keypoints (missing from the models?)")
        sizes = {len(keypoints[o]["kp"]) for o in obj_ids}
        if len(sizes) != 1:
            raise So3poseError(f"objects have different numbers of keypoints: {sorted(sizes)}")
        if n_points < 1:
            raise So3poseError(f"n_points must be positive, got {n_points}")
        self.splits = list(splits)
        self.obj_ids = [int(o) for o in obj_ids]
        self.keypoints = {o: keypoints[o] for o in self.obj_ids}
        self.n_points = int(n_points)
        self.with_depth = bool(with_depth)
        self.drop_plane = bool(drop_plane)
        self.targets = bool(targets)
        if not 0.0 <= rgb_dropout <= 1.0:
            raise So3poseError(f"rgb_dropout must be a probability in [0, 1], got {rgb_dropout}")
        self.rgb_dropout = float(rgb_dropout)
        self.grey = bool(grey)
        self.max_depth = check_max_depth(max_depth)
        self.augment = self._per_split(augment, "augment")
        self.depth_fill = self._per_split(depth_fill, "depth_fill")
        self.seed = int(seed)
        self.image_scale = float(image_scale)
        self.min_points = int(min_points)
        self.epoch = 0
        self.n_skipped = 0
        self.skipped: list[tuple[str, str]] = []
        self._ends = np.cumsum([len(s) for s in self.splits]).tolist()

    def _per_split(self, flag: bool | list[bool], name: str) -> list[bool]:
        if isinstance(flag, bool | np.bool_):
            return [bool(flag)] * len(self.splits)
        flags = [bool(f) for f in flag]
        if len(flags) != len(self.splits):
            raise So3poseError(f"{name}: got {len(flags)} values for {len(self.splits)} splits")
        return flags

    def __len__(self) -> int:
        return self._ends[-1] if self._ends else 0

    def set_epoch(self, epoch: int) -> None:
        """Change the random draws (points, augmentation) of every item for a new epoch."""
        self.epoch = int(epoch)

    def locate(self, i: int) -> tuple[int, int]:
        """``(split index, frame index in that split)`` of item ``i``."""
        if not 0 <= i < len(self):
            raise IndexError(f"item {i} out of range for {len(self)} items")
        s = bisect.bisect_right(self._ends, i)
        return s, i - (self._ends[s - 1] if s else 0)

    def describe(self, i: int) -> str:
        """A name of item ``i`` for messages: ``<dataset>/<split> scene S image I``."""
        s, j = self.locate(i)
        split = self.splits[s]
        scene_id, im_id = split.key(j)
        return f"{split.dataset_dir}/{split.split} scene {scene_id} image {im_id}"

    def load(self, i: int) -> dict[str, Any]:
        """Item ``i``; raises So3poseError (including TooFewPoints) instead of skipping."""
        s, j = self.locate(i)
        rng = np.random.default_rng([self.seed, self.epoch, i])
        frame = self.splits[s][j]
        grey = self.grey
        if self.augment[s]:
            from so3pose.data.augment import degrade

            frame.rgb, frame.depth = degrade(frame.rgb, frame.depth, rng)
            drop = np.random.default_rng([self.seed, self.epoch, i, 1])  # own stream
            grey |= self.rgb_dropout > 0 and drop.random() < self.rgb_dropout
        if grey:
            frame.rgb = np.full_like(frame.rgb, 128)
        frame.depth = beyond_missing(frame.depth, self.max_depth)
        if self.depth_fill[s]:
            from so3pose.data.depth_fill import fill_depth

            frame.depth = fill_depth(frame.depth)
        sample = make_sample(
            frame if self.targets else dataclasses.replace(frame, instances=[]), self.obj_ids,
            self.keypoints, self.n_points, rng, self.image_scale, self.min_points,
            self.drop_plane, with_plane_mask=self.with_depth,
        )  # fmt: skip
        if not self.targets:
            sample["gt"] = [bop.GTInstance(obj_id=x.obj_id, R=x.R, t=x.t) for x in frame.instances]
        if self.with_depth:
            sample.update(depth_entries(frame.depth, frame.K))
        return sample

    def __getitem__(self, i: int) -> dict[str, Any] | None:
        """Item ``i``, or ``None`` (counted) when its frame cannot be used."""
        try:
            return self.load(i)
        except So3poseError as e:
            self.n_skipped += 1
            where = self.describe(i)
            if len(self.skipped) < MAX_LOGGED_SKIPS:
                self.skipped.append((where, str(e)))
                log.warning("skipping %s: %s", where, e)
            return None


STACKED = ("rgb", "points", "normals", "pix_idx", "labels", "kp_ofst", "ctr_ofst", "K")
OPTIONAL_STACKED = ("depth", "K_depth", "plane_mask")
"""Stacked when every kept sample has them (``PoseDataset(with_depth=True)``)."""


def collate(samples: list[dict[str, Any] | None]) -> dict[str, Any]:
    """Stack samples into the Batch dict, dropping skipped (``None``) ones.

    Returns:
        the Batch dict (see the module docstring) with ``n_skipped`` (dropped samples) and
        ``batch_size`` (kept samples). When every sample was skipped the dict holds only
        ``n_skipped``, ``batch_size`` (0) and ``gt`` (empty): check ``batch["batch_size"]``.

    Raises:
        So3poseError: kept samples of different image sizes or point counts.
    """
    kept = [s for s in samples if s is not None]
    batch: dict[str, Any] = {"n_skipped": len(samples) - len(kept), "batch_size": len(kept)}
    if not kept:
        batch["gt"] = []
        return batch
    optional = [k for k in OPTIONAL_STACKED if all(k in s for s in kept)]
    for key in (*STACKED, *optional):
        shapes = {tuple(s[key].shape) for s in kept}
        if len(shapes) != 1:
            raise So3poseError(f"cannot batch samples with different {key} shapes: {shapes}")
        batch[key] = torch.stack([s[key] for s in kept])
    batch["scene_id"] = torch.tensor([s["scene_id"] for s in kept], dtype=torch.int64)
    batch["im_id"] = torch.tensor([s["im_id"] for s in kept], dtype=torch.int64)
    batch["gt"] = [s["gt"] for s in kept]
    return batch
