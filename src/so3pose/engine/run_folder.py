"""Preparing a run folder for training: objects, keypoints, model points, datasets.

See :mod:`so3pose.engine` for the layout. Everything inference needs (model config, object ids,
keypoints, model points, diameters) is also stored inside every checkpoint, so a checkpoint file
alone is enough for :class:`so3pose.Estimator`.
"""

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Subset

from so3pose.config import CropTrainConfig, TrainConfig
from so3pose.engine import RunPaths
from so3pose.engine.distributed import DistInfo, barrier
from so3pose.engine.logging_utils import write_json_atomic
from so3pose.errors import So3poseError

MAX_MODEL_POINTS = 4000


@dataclass
class RunInfo:
    """What training resolved from the datasets."""

    obj_ids: list[int]
    keypoints: dict[int, dict[str, np.ndarray]]
    """obj_id -> {"kp": (K, 3), "ctr": (3,)} metres, object frame."""
    models_info: dict[int, Any]
    """obj_id -> so3pose.data.bop.ModelInfo."""
    model_points: dict[int, np.ndarray]
    """obj_id -> (P, 3) float32 points on the model surface, metres, object frame."""
    splits: list[tuple[str, str]]
    """(dataset dir, split) pairs used for training."""


def train_splits(dataset: Path, wanted: list[str] | None) -> list[str]:
    """Training split names of a dataset: ``wanted`` (checked) or every ``train*`` folder."""
    if wanted:
        missing = [s for s in wanted if not (dataset / s).is_dir()]
        if missing:
            raise So3poseError(f"--split {missing[0]}: no folder {dataset / missing[0]}")
        return list(wanted)
    names = sorted(p.name for p in dataset.iterdir() if p.is_dir() and p.name.startswith("train"))
    if not names:
        raise So3poseError(f"--data {dataset}: no 'train*' split folder (use --split NAME)")
    return names


def resolve_objects(cfg: TrainConfig | CropTrainConfig):
    """obj_ids, models_info and the models folder of each object, over all datasets."""
    from so3pose.data import bop

    infos: dict[int, Any] = {}
    models_dir: dict[int, Path] = {}
    for d in cfg.data:
        path = Path(d)
        if not path.is_dir():
            raise So3poseError(f"--data {d}: folder not found")
        info_path = path / "models" / "models_info.json"
        if not info_path.is_file():
            raise So3poseError(f"--data {d}: no models/models_info.json (not a BOP dataset)")
        for obj_id, info in bop.load_models_info(info_path).items():
            if obj_id not in infos:
                infos[obj_id], models_dir[obj_id] = info, path / "models"
    obj_ids = sorted(infos)
    if cfg.obj_ids is not None:
        unknown = sorted(set(cfg.obj_ids) - set(infos))
        if unknown:
            raise So3poseError(f"--obj-ids: object {unknown[0]} is in no dataset's models_info")
        obj_ids = sorted(set(cfg.obj_ids))
    return obj_ids, {i: infos[i] for i in obj_ids}, {i: models_dir[i] for i in obj_ids}


def _model_points(models_dir: Path, obj_id: int) -> np.ndarray:
    """(P, 3) float32 points on the model surface (area-uniform), metres, for ICP and overlays.

    Surface samples rather than vertices: low-poly meshes (a box has 8 vertices) need them.
    """
    from so3pose.data import bop
    from so3pose.keypoints import sample_surface

    model = bop.load_model(models_dir, obj_id)
    if model.faces is None or len(model.faces) == 0:  # a point cloud: subsample its vertices
        verts = np.asarray(model.vertices, dtype=np.float32)
        if len(verts) > MAX_MODEL_POINTS:
            idx = np.random.default_rng(obj_id).choice(len(verts), MAX_MODEL_POINTS, replace=False)
            verts = verts[np.sort(idx)]
        return verts
    return sample_surface(model.vertices, model.faces, MAX_MODEL_POINTS, seed=obj_id).astype(
        np.float32
    )


def prepare_run(cfg: TrainConfig, resume: bool, info: DistInfo) -> RunInfo:
    """Check the run folder, resolve objects, write keypoints, models_info and model points.

    Rank 0 writes; the other ranks wait and then read the keypoint cache rank 0 wrote.
    """
    from so3pose.data import bop
    from so3pose.keypoints import load_or_compute_keypoints

    paths = RunPaths(Path(cfg.out))
    if not resume and paths.last.exists():
        raise So3poseError(f"--out {cfg.out} already holds a run; use --resume or another --out")
    obj_ids, infos, models_dir = resolve_objects(cfg)
    splits = [(d, s) for d in cfg.data for s in train_splits(Path(d), cfg.train_splits)]
    if cfg.val_split is not None and not (Path(cfg.data[0]) / cfg.val_split).is_dir():
        raise So3poseError(f"--val-split {cfg.val_split}: no folder in {cfg.data[0]}")
    keypoints: dict[int, dict[str, np.ndarray]] = {}
    points: dict[int, np.ndarray] = {}
    for rank_turn in (True, False):
        if info.is_main == rank_turn:
            for obj_id in obj_ids:
                keypoints.update(
                    load_or_compute_keypoints(
                        models_dir[obj_id], [obj_id], cfg.n_keypoints, cache_path=paths.keypoints
                    )
                )
                points[obj_id] = _model_points(models_dir[obj_id], obj_id)
        if rank_turn:
            barrier(info)
    run = RunInfo(obj_ids, keypoints, infos, points, splits)
    if info.is_main:
        bop.write_models_info(paths.models_info, infos)
        paths.model_points.parent.mkdir(parents=True, exist_ok=True)
        tmp = paths.model_points.with_name("model_points.tmp.npz")
        arrays: dict[str, Any] = {f"obj_{i:06d}": p for i, p in points.items()}
        np.savez(tmp, **arrays)
        tmp.replace(paths.model_points)
    barrier(info)
    return run


def write_run_config(cfg: TrainConfig, run: RunInfo, model_config: dict[str, Any]) -> None:
    """``RUN/config.json``: resolved training config, model config, objects, splits."""
    write_json_atomic(RunPaths(Path(cfg.out)).config, {
        "format": "so3pose-run", "train": cfg.to_dict(), "model_name": cfg.model,
        "model_config": model_config, "obj_ids": run.obj_ids,
        "splits": [list(s) for s in run.splits],
        "data_dirs": [str(Path(d).resolve()) for d in cfg.data],
    })  # fmt: skip


def build_datasets(cfg: TrainConfig, run: RunInfo):
    """Training PoseDataset over all splits, and the validation one (or ``None``)."""
    from so3pose.data.bop_images import BopSplit
    from so3pose.data.dataset import PoseDataset

    n_points = cfg.resolved_n_points
    common: dict[str, Any] = dict(
        image_scale=cfg.image_scale, depth_fill=cfg.depth_fill, drop_plane=cfg.drop_plane
    )
    train_splits_ = [BopSplit(d, s) for d, s in run.splits]
    train_set = PoseDataset(
        train_splits_, run.obj_ids, run.keypoints, n_points, augment=cfg.augment,
        seed=cfg.seed, rgb_dropout=cfg.rgb_dropout, **common,
    )  # fmt: skip
    val_set = None
    if cfg.val_split is not None:
        val = PoseDataset(
            [BopSplit(cfg.data[0], cfg.val_split)], run.obj_ids, run.keypoints, n_points,
            augment=False, seed=cfg.seed + 1, **common,
        )  # fmt: skip
        val_set = subset(val, cfg.max_val_frames)
    return train_set, val_set


def model_config_dict(model: torch.nn.Module) -> dict[str, Any]:
    """The model's PoseNetConfig as a plain dict (for checkpoints and comparisons)."""
    for name in ("config", "cfg"):
        c = getattr(model, name, None)
        if c is not None and dataclasses.is_dataclass(c) and not isinstance(c, type):
            return dataclasses.asdict(c)
    raise So3poseError("model has no PoseNetConfig attribute 'config' or 'cfg'")


def checkpoint_meta(run: RunInfo) -> dict[str, Any]:
    """Inference metadata stored in every checkpoint (weights_only-loadable)."""
    from so3pose.keypoints import keypoints_with_centre

    return {
        "obj_ids": [int(i) for i in run.obj_ids],
        "keypoints": {
            str(i): torch.from_numpy(keypoints_with_centre(run.keypoints[i]).copy())
            for i in run.obj_ids
        },
        "model_points": {str(i): torch.from_numpy(run.model_points[i]) for i in run.obj_ids},
        "diameters": {str(i): float(run.models_info[i].diameter) for i in run.obj_ids},
        "symmetric_ids": [int(i) for i in run.obj_ids if run.models_info[i].is_symmetric],
    }


def subset(dataset, n: int):
    """The first ``n`` items of a dataset (all when it is shorter)."""
    return dataset if len(dataset) <= n else Subset(dataset, list(range(n)))
