"""Crop caches: the object-centred crops of every ground-truth instance of a split, cut once.

:func:`build_crop_cache` cuts ``per_instance`` crops (:func:`so3pose.data.crops.make_crop`) of
each ground-truth instance of a split, with the mask errors of ``seg_noise``, and writes them
stacked into one ``.npz`` (named by :func:`cache_name`; written atomically, reused while its
settings match). :class:`CropSet` holds caches as tensors and draws the batches of the
stage-2 training (:mod:`so3pose.engine.train_crops`).

Cache arrays (M crops, S stored points, K + 1 keypoints with the centre last; frames and units
as :mod:`so3pose.data.crops`: camera axes, metres, crop points minus their own mean):

    points, normals, rgb, obj_coords  (M, S, 3) float32      fg          (M, S) bool
    kp          (M, K + 1, 3) float32 keypoints minus the crop centre
    centre      (M, 3) float64 camera frame                   obj_id      (M,) int
    R, t        (M, 3, 3), (M, 3) ground-truth pose           n_distinct  (M,) int
    frame, inst (M,) the frame's index in the split, the instance's in the frame
    missing_obj (I,) object ids of the instances without a crop (too few points)
    meta        JSON of the settings (absent in caches written before it was added)
"""

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from so3pose.data.bop_images import BopSplit
from so3pose.data.crops import make_crop, stack_crops
from so3pose.errors import So3poseError

__all__ = ["CropSet", "build_crop_cache", "cache_name", "offset_targets"]

_PER_CROP = ("points", "normals", "rgb", "fg", "kp", "obj_id", "cls", "centre", "R", "t")


def cache_name(split: str, per_instance: int, seg_noise: int, store: int) -> str:
    """File name of a split's crop cache: ``crops_<split>_<seg_noise>px_<per>x<store>.npz``."""
    return f"crops_{split}_{seg_noise}px_{per_instance}x{store}.npz"


def _meta(split: str, n_frames: int, keypoints: Mapping[int, np.ndarray], **settings) -> str:
    objects = {str(o): np.asarray(k, np.float64).round(9).tolist() for o, k in keypoints.items()}
    doc = {"split": split, "frames": n_frames, "keypoints": objects, **settings}
    return json.dumps(doc, sort_keys=True)


def _stored_meta(path: Path) -> str | None:
    with np.load(path) as z:
        return str(z["meta"]) if "meta" in z.files else None


def build_crop_cache(
    dataset: str | Path,
    split: str,
    keypoints: Mapping[int, np.ndarray],
    out: str | Path,
    per_instance: int,
    seg_noise: int,
    store: int,
    seed: int,
) -> Path:
    """Crops of every ground-truth instance of a split -> the ``.npz`` file ``out``.

    Args:
        dataset: BOP dataset folder; split: its split folder name (with ``mask_visib/``).
        keypoints: obj_id -> (K + 1, 3) keypoints, centre last (object frame, metres); the
            instances of other objects are left out.
        out: the cache file; when it exists with the same settings (or from before settings
            were recorded) it is returned as it is.
        per_instance: crops cut per instance; seg_noise: mask erode/dilate radius, pixels
            (:func:`so3pose.data.crops.make_crop`); store: points per crop.
        seed: seed of the crop draws and the mask errors.

    Raises:
        So3poseError: an unreadable split (missing masks, images or scene files).
    """
    out = Path(out)
    frames = BopSplit(dataset, split)
    meta = _meta(split, len(frames), keypoints, per_instance=per_instance, seg_noise=seg_noise,
                 store=store, seed=seed)  # fmt: skip
    if out.is_file() and _stored_meta(out) in (None, meta):
        return out
    rng = np.random.default_rng(seed)
    crops, missing, t0 = [], [], time.time()
    for i in range(len(frames)):
        f = frames[i]
        for j, inst in enumerate(f.instances):
            if inst.obj_id not in keypoints:
                continue
            for r in range(per_instance):
                c = make_crop(f, inst, keypoints[inst.obj_id], store, rng, seg_noise)
                if c is not None:
                    crops.append((i, j, c))
                elif r == 0:
                    missing.append(inst.obj_id)
        if i % 200 == 0:
            print(f"crops of {split}: frame {i}/{len(frames)}, {len(crops)} crops, "
                  f"{time.time() - t0:.0f} s", flush=True)  # fmt: skip
    if not crops:
        raise So3poseError(f"{Path(dataset) / split}: no instance with a crop (>= 30 points)")
    arrays: dict[str, Any] = stack_crops([c for _, _, c in crops])
    arrays["frame"] = np.array([i for i, _, _ in crops])
    arrays["inst"] = np.array([j for _, j, _ in crops])
    arrays["missing_obj"] = np.array(missing, dtype=np.int64)
    arrays["meta"] = np.array(meta)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, out)
    print(f"wrote {out}: {len(crops)} crops, {len(missing)} instances without a crop", flush=True)
    return out


def offset_targets(points: Tensor, kp: Tensor) -> Tensor:
    """Keypoint offsets ``(B, K + 1, N, 3)``, point minus keypoint, of crop points ``(B, N, 3)``
    and keypoints ``(B, K + 1, 3)`` (both in the crop's centred frame, metres)."""
    return points[:, None] - kp[:, :, None]


class CropSet:
    """Crops of one or more caches as tensors, with the class index of each crop.

    Attributes (M crops, S stored points): ``points``, ``normals``, ``rgb`` (M, S, 3) float32;
    ``fg`` (M, S) float (1 inside the true visible mask); ``kp`` (M, K + 1, 3); ``cls`` (M,)
    class index into the object ids; ``obj_id`` (M,), ``centre`` (M, 3), ``R``, ``t`` numpy;
    ``missing`` the object ids of the instances without a crop.
    """

    points: Tensor
    normals: Tensor
    rgb: Tensor
    fg: Tensor
    kp: Tensor
    cls: Tensor
    obj_id: np.ndarray
    centre: np.ndarray
    R: np.ndarray
    t: np.ndarray
    missing: np.ndarray

    @classmethod
    def load(cls, path: str | Path, obj_ids: Sequence[int]) -> "CropSet":
        """The crops of the objects ``obj_ids`` (sorted; class ``i`` is ``obj_ids[i]``)."""
        ids = np.asarray(sorted(obj_ids))
        with np.load(path) as z:
            keep = np.isin(z["obj_id"], ids)
            out = object.__new__(cls)
            for name in ("points", "normals", "rgb", "kp"):
                setattr(out, name, torch.from_numpy(z[name][keep]))
            out.fg = torch.from_numpy(z["fg"][keep]).float()
            out.obj_id, out.centre = z["obj_id"][keep], z["centre"][keep]
            out.R, out.t = z["R"][keep], z["t"][keep]
            out.cls = torch.from_numpy(np.searchsorted(ids, out.obj_id))
            out.missing = z["missing_obj"][np.isin(z["missing_obj"], ids)]
        return out

    @classmethod
    def concat(cls, sets: Sequence["CropSet"]) -> "CropSet":
        """One set of the crops (and the missing instances) of ``sets``, in order."""
        out = object.__new__(cls)
        for name in (*_PER_CROP, "missing"):
            parts = [getattr(s, name) for s in sets]
            join = torch.cat if isinstance(parts[0], Tensor) else np.concatenate
            setattr(out, name, join(parts))
        return out

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, stride: int) -> "CropSet":
        """Every ``stride``-th crop (a cheaper held-out set). The missing instances are all
        kept, so a subset's scores count every instance without a crop as a failure."""
        out = object.__new__(CropSet)
        for name in _PER_CROP:
            setattr(out, name, getattr(self, name)[::stride])
        out.missing = self.missing
        return out

    def batch(self, ix: Tensor, m: int, g: torch.Generator | None, jitter: bool):
        """Points, normals, colours, fg, class, keypoints of crops ``ix (B,)``, ``m`` points each.

        Training (``g`` given): ``m`` distinct stored points at random per crop and, with
        ``jitter``, a colour gain per crop (0.75-1.25, times 0.9-1.1 per channel) plus noise of
        0.02; evaluation (``g`` None): the first ``m`` stored points (a random draw already).

        Returns:
            ``(B, m, 3)`` points, normals, colours in [0, 1], ``(B, m)`` fg, ``(B,)`` class,
            ``(B, K + 1, 3)`` keypoints.
        """
        b = torch.arange(len(ix))[:, None]
        n_store = self.points.shape[1]
        if g is None:
            sub = torch.arange(m).expand(len(ix), m)
        else:
            sub = torch.argsort(torch.rand(len(ix), n_store, generator=g), 1)[:, :m]
        p, n, rgb, fg = (x[ix][b, sub] for x in (self.points, self.normals, self.rgb, self.fg))
        if jitter and g is not None:
            gain = 0.75 + 0.5 * torch.rand(len(ix), 1, 1, generator=g)
            gain = gain * (0.9 + 0.2 * torch.rand(len(ix), 1, 3, generator=g))
            rgb = (rgb * gain + 0.02 * torch.randn(rgb.shape, generator=g)).clamp(0, 1)
        return p, n, rgb, fg, self.cls[ix], self.kp[ix]
