"""Lazy reader of the images of a BOP split: RGB, depth (metres), visible masks and GT poses.

``BopSplit(dataset_dir, split)`` reads only the JSON annotations when it is constructed
(``scene_gt.json``, ``scene_camera.json``, ``scene_gt_info.json`` of every scene, and the targets
file when given) and keeps them as a compact numpy index, so that memory does not grow with the
number of images beyond a few hundred bytes per GT instance and the object pickles cheaply to
DataLoader workers (no open file handles, no per-image Python objects). ``split[i]`` reads the
images of frame ``i`` from disk.

Files per scene (BOP scene-wise layout, read through ``so3pose.data.bop`` for the JSON):
    ``rgb/{im_id:06d}.png|.jpg`` (or ``gray/`` for grey-level datasets),
    ``depth/{im_id:06d}.png`` (uint16; metres = value * depth_scale / 1000),
    ``mask_visib/{im_id:06d}_{gt_idx:06d}.png`` (visible mask of the gt_idx-th GT instance).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from so3pose.data import bop
from so3pose.errors import So3poseError

RGB_DIRS = ("rgb", "gray")
RGB_EXTS = (".png", ".jpg", ".jpeg", ".tif")


@dataclass
class Instance:
    """One ground-truth object instance of a frame.

    Attributes:
        obj_id: BOP object id.
        R: (3, 3) float64 rotation, object to camera (``x_cam = R @ x_obj + t``).
        t: (3,) float64 translation, metres, camera frame.
        visib_fract: visible fraction from ``scene_gt_info.json``; NaN when that file is absent.
        mask_visib: (H, W) bool visible mask, or None when masks are not loaded.
        gt_idx: index of the instance in the image's ``scene_gt.json`` list (names its mask file).
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    visib_fract: float
    mask_visib: np.ndarray | None = None
    gt_idx: int = 0


@dataclass
class Frame:
    """One RGB-D image of a BOP split with its ground truth.

    Attributes:
        scene_id: BOP scene id.
        im_id: BOP image id.
        rgb: (H, W, 3) uint8 colour image (grey images are repeated over 3 channels).
        depth: (H, W) float32 depth (z) in metres; 0 where missing.
        K: (3, 3) float64 intrinsics (pixel (u, v) covers [u, u+1) x [v, v+1)).
        instances: GT instances (only the targeted objects when the split has a targets file).
    """

    scene_id: int
    im_id: int
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    instances: list[Instance]


def _open_image(path: Path) -> np.ndarray:
    """Decode an image file to a numpy array; So3poseError naming the file when that fails."""
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("RGB", "L", "I;16", "I;16B", "I;16L", "I"):
                arr = np.array(im)
            else:
                arr = np.array(im.convert("RGB"))
    except FileNotFoundError:
        raise So3poseError(f"{path}: file not found") from None
    except (OSError, SyntaxError, ValueError) as e:  # PIL's errors for corrupt/truncated files
        raise So3poseError(f"{path}: cannot read image ({e})") from None
    return arr


def read_rgb(path: str | Path) -> np.ndarray:
    """Read a colour or grey image as (H, W, 3) uint8 (16-bit grey keeps its top 8 bits)."""
    path = Path(path)
    arr = _open_image(path)
    if arr.dtype != np.uint8:
        arr = (arr.astype(np.int64) >> 8).clip(0, 255).astype(np.uint8)
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise So3poseError(f"{path}: expected a colour or grey image, got shape {arr.shape}")
    return arr


def read_depth(path: str | Path, depth_scale: float) -> np.ndarray:
    """Read a BOP depth PNG as (H, W) float32 metres: ``value * depth_scale / 1000``."""
    path = Path(path)
    arr = _open_image(path)
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.integer):
        raise So3poseError(f"{path}: expected a single-channel integer depth image")
    return (arr.astype(np.float64) * (float(depth_scale) / 1000.0)).astype(np.float32)


def read_mask(path: str | Path) -> np.ndarray:
    """Read a mask PNG as (H, W) bool (non-zero = inside)."""
    path = Path(path)
    arr = _open_image(path)
    if arr.ndim == 3:
        arr = arr.max(axis=2)
    return arr > 0


class BopSplit:
    """The frames of one split of a BOP dataset, read lazily.

    Args:
        dataset_dir: BOP dataset folder (holding ``models/`` and the split folders).
        split: split folder name (``train``, ``train_pbr``, ``test``, ...).
        targets_path: optional ``test_targets_bop19.json``: keep only the images it lists and,
            in each, only the GT instances of the objects it lists for that image.
        load_masks: read the visible masks of the instances (``Instance.mask_visib``); a split
            without ``mask_visib/`` (often real test data) needs ``load_masks=False``.

    Raises:
        So3poseError: missing split folder or scene JSON files, malformed JSON, or a target
            naming an image that is not in the split.
    """

    def __init__(
        self,
        dataset_dir: str | Path,
        split: str,
        targets_path: str | Path | None = None,
        load_masks: bool = True,
    ) -> None:
        self.dataset_dir = Path(dataset_dir)
        self.split = split
        self.load_masks = load_masks
        self.targets_path = None if targets_path is None else Path(targets_path)
        self._models_info: dict[int, bop.ModelInfo] | None = None
        wanted = None if targets_path is None else self._read_targets(Path(targets_path))
        self._build_index(wanted)

    # ---- index (JSON only) -------------------------------------------------------------------

    @staticmethod
    def _read_targets(path: Path) -> dict[tuple[int, int], set[int]]:
        wanted: dict[tuple[int, int], set[int]] = {}
        for t in bop.load_targets(path):
            wanted.setdefault((t.scene_id, t.im_id), set()).add(t.obj_id)
        return wanted

    def _build_index(self, wanted: dict[tuple[int, int], set[int]] | None) -> None:
        scenes, ims, Ks, scales, starts = [], [], [], [], [0]
        first_seen: dict[int, tuple[Path, int]] = {}
        objs, Rs, ts, vfs, gt_idx = [], [], [], [], []
        scene_list = bop.scene_ids(self.dataset_dir, self.split)
        if wanted is not None:
            targeted = {k[0] for k in wanted}
            scene_list = [s for s in scene_list if s in targeted]
        for scene_id in scene_list:
            sdir = bop.scene_dir(self.dataset_dir, self.split, scene_id)
            cams = bop.load_scene_camera(sdir / "scene_camera.json")
            gt_path, info_path = sdir / "scene_gt.json", sdir / "scene_gt_info.json"
            gts = bop.load_scene_gt(gt_path) if gt_path.is_file() else {}
            infos = bop.load_scene_gt_info(info_path) if info_path.is_file() else {}
            for im_id in sorted(cams):
                if wanted is not None and (scene_id, im_id) not in wanted:
                    continue
                keep = None if wanted is None else wanted[(scene_id, im_id)]
                inst_list = gts.get(im_id, [])
                info_list = infos.get(im_id)
                if info_list is not None and len(info_list) != len(inst_list):
                    raise So3poseError(
                        f"{info_path}: image {im_id} has {len(info_list)} entries but "
                        f"{gt_path.name} has {len(inst_list)}"
                    )
                for j, inst in enumerate(inst_list):
                    if keep is not None and inst.obj_id not in keep:
                        continue
                    objs.append(inst.obj_id)
                    first_seen.setdefault(inst.obj_id, (gt_path, im_id))
                    Rs.append(inst.R)
                    ts.append(inst.t)
                    vfs.append(np.nan if info_list is None else info_list[j]["visib_fract"])
                    gt_idx.append(j)
                scenes.append(scene_id)
                ims.append(im_id)
                Ks.append(cams[im_id].K)
                scales.append(cams[im_id].depth_scale)
                starts.append(len(objs))
        if wanted is not None:
            found = set(zip(scenes, ims, strict=True))
            missing = sorted(set(wanted) - found)
            if missing:
                s, i = missing[0]
                raise So3poseError(
                    f"{self.targets_path}: {len(missing)} targeted image(s) not in split "
                    f"{self.split!r} of {self.dataset_dir}, e.g. scene {s} image {i}"
                )
        self._check_objects(first_seen)
        self._scene = np.asarray(scenes, dtype=np.int64)
        self._im = np.asarray(ims, dtype=np.int64)
        self._K = np.asarray(Ks, dtype=np.float64).reshape(-1, 3, 3)
        self._depth_scale = np.asarray(scales, dtype=np.float64)
        self._start = np.asarray(starts, dtype=np.int64)
        self._obj = np.asarray(objs, dtype=np.int64)
        self._R = np.asarray(Rs, dtype=np.float64).reshape(-1, 3, 3)
        self._t = np.asarray(ts, dtype=np.float64).reshape(-1, 3)
        self._vf = np.asarray(vfs, dtype=np.float64)
        self._gt_idx = np.asarray(gt_idx, dtype=np.int64)

    def _check_objects(self, first_seen: dict[int, tuple[Path, int]]) -> None:
        """GT objects must be in ``models/models_info.json`` when the dataset has one."""
        info_path = self.dataset_dir / "models" / "models_info.json"
        if not info_path.is_file():
            return
        unknown = sorted(set(first_seen) - set(self.models_info))
        if unknown:
            path, im_id = first_seen[unknown[0]]
            raise So3poseError(
                f"{path}: image {im_id} has object {unknown[0]}, which is not in {info_path}"
            )

    # ---- public API ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._scene)

    def __repr__(self) -> str:
        return f"BopSplit({str(self.dataset_dir)!r}, {self.split!r}, {len(self)} images)"

    @property
    def keys(self) -> list[tuple[int, int]]:
        """``(scene_id, im_id)`` of every frame, in index order."""
        return list(zip(self._scene.tolist(), self._im.tolist(), strict=True))

    def key(self, i: int) -> tuple[int, int]:
        """``(scene_id, im_id)`` of frame ``i``."""
        i = self._check_index(i)
        return int(self._scene[i]), int(self._im[i])

    @property
    def obj_ids(self) -> list[int]:
        """Sorted ids of the objects that have GT instances in the (filtered) split."""
        return sorted(set(self._obj.tolist()))

    @property
    def models_info(self) -> dict[int, bop.ModelInfo]:
        """``models/models_info.json`` of the dataset (read on first access)."""
        if self._models_info is None:
            self._models_info = bop.load_models_info(
                self.dataset_dir / "models" / "models_info.json"
            )
        return self._models_info

    def _check_index(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame index {i} out of range for {n} frames")
        return i % n

    def camera(self, i: int) -> tuple[np.ndarray, float]:
        """``(K (3, 3), depth_scale)`` of frame ``i``, from the index (no file read)."""
        i = self._check_index(i)
        return self._K[i].copy(), float(self._depth_scale[i])

    def instances(self, i: int) -> list[Instance]:
        """GT instances of frame ``i`` without masks, from the index (no file read)."""
        i = self._check_index(i)
        return [
            Instance(
                obj_id=int(self._obj[j]),
                R=self._R[j].copy(),
                t=self._t[j].copy(),
                visib_fract=float(self._vf[j]),
                mask_visib=None,
                gt_idx=int(self._gt_idx[j]),
            )
            for j in range(self._start[i], self._start[i + 1])
        ]

    def gt(self, i: int) -> list[bop.GTInstance]:
        """GT poses of frame ``i`` as ``bop.GTInstance`` (no file read)."""
        return [bop.GTInstance(obj_id=x.obj_id, R=x.R, t=x.t) for x in self.instances(i)]

    def scene_dir(self, i: int) -> Path:
        i = self._check_index(i)
        return bop.scene_dir(self.dataset_dir, self.split, int(self._scene[i]))

    def rgb_path(self, i: int) -> Path:
        """Path of the colour (or grey) image of frame ``i``; So3poseError when none exists."""
        sdir, im_id = self.scene_dir(i), int(self._im[self._check_index(i)])
        for d in RGB_DIRS:
            for ext in RGB_EXTS:
                p = sdir / d / f"{im_id:06d}{ext}"
                if p.is_file():
                    return p
        raise So3poseError(f"{sdir / 'rgb' / f'{im_id:06d}.png'}: file not found (nor .jpg)")

    def depth_path(self, i: int) -> Path:
        sdir, im_id = self.scene_dir(i), int(self._im[self._check_index(i)])
        return sdir / "depth" / f"{im_id:06d}.png"

    def mask_path(self, i: int, gt_idx: int) -> Path:
        sdir, im_id = self.scene_dir(i), int(self._im[self._check_index(i)])
        return sdir / "mask_visib" / f"{im_id:06d}_{gt_idx:06d}.png"

    def missing_mask_dir(self) -> Path | None:
        """The first ``mask_visib/`` folder missing in a scene with GT instances, else None.

        Only what needs the masks (training targets, ``evaluate --oracle``) checks this; the
        network's evaluation reads no mask (``load_masks=False``).
        """
        with_gt = self._start[1:] > self._start[:-1]
        for scene_id in sorted(set(self._scene[with_gt].tolist())):
            d = bop.scene_dir(self.dataset_dir, self.split, scene_id) / "mask_visib"
            if not d.is_dir():
                return d
        return None

    def __getitem__(self, i: int) -> Frame:
        """Read frame ``i`` (RGB, depth, masks) from disk.

        Raises:
            So3poseError: a missing or unreadable image (named), images of different sizes, or
                a depth image without any valid pixel.
        """
        i = self._check_index(i)
        K, depth_scale = self.camera(i)
        rgb = read_rgb(self.rgb_path(i))
        depth_path = self.depth_path(i)
        if not depth_path.is_file():
            raise So3poseError(f"{depth_path}: depth file not found")
        depth = read_depth(depth_path, depth_scale)
        if depth.shape != rgb.shape[:2]:
            raise So3poseError(
                f"{depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but the colour image "
                f"is {rgb.shape[1]}x{rgb.shape[0]}"
            )
        if not np.any(depth > 0):
            raise So3poseError(f"{depth_path}: depth image has no valid pixel (all zero)")
        instances = self.instances(i)
        if self.load_masks:
            for inst in instances:
                path = self.mask_path(i, inst.gt_idx)
                if not path.is_file():
                    raise So3poseError(f"{path}: mask file not found")
                mask = read_mask(path)
                if mask.shape != depth.shape:
                    raise So3poseError(
                        f"{path}: mask is {mask.shape[1]}x{mask.shape[0]}, image is "
                        f"{depth.shape[1]}x{depth.shape[0]}"
                    )
                inst.mask_visib = mask
        return Frame(
            scene_id=int(self._scene[i]),
            im_id=int(self._im[i]),
            rgb=rgb,
            depth=depth,
            K=K,
            instances=instances,
        )
