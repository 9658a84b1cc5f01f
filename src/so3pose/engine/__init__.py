"""Training, evaluation and prediction loops, and the run-folder layout they share.

Run folder ``RUN/``:
    ``config.json``       resolved :class:`so3pose.config.TrainConfig` + model config + obj_ids
    ``keypoints.json``    per object: 8 FPS keypoints and the centre, metres, object frame
    ``models_info.json``  BOP models_info of the trained objects (mm, BOP layout)
    ``models/model_points.npz``  per object ``obj_XXXXXX``: (P, 3) float32 points sampled on the
                          model surface, metres, object frame (ICP, overlays)
    ``checkpoints/last.pt``, ``checkpoints/best.pt``
    ``log.jsonl``         metrics, one JSON record per line (``train`` per step, ``val`` per
                          validation, ``resume``; after a resume, the steps redone since the
                          last checkpoint appear twice, the later records being the kept ones)
    ``stage2/``           the crop-network training of ``so3pose train --stage 2`` (config,
                          crop caches, ``checkpoint.pt``, ``curve.csv``; see
                          :mod:`so3pose.engine.train_crops`)
    ``stage2.pt``         its crop network, attached to the run's checkpoints
                          (:mod:`so3pose.stage2`)
"""

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RunPaths:
    """File names inside a run folder."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def keypoints(self) -> Path:
        return self.root / "keypoints.json"

    @property
    def models_info(self) -> Path:
        return self.root / "models_info.json"

    @property
    def model_points(self) -> Path:
        return self.root / "models" / "model_points.npz"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def last(self) -> Path:
        return self.checkpoints / "last.pt"

    @property
    def best(self) -> Path:
        return self.checkpoints / "best.pt"

    @property
    def log(self) -> Path:
        return self.root / "log.jsonl"


__all__ = ["RunPaths"]
