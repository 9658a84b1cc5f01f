"""Configurations of the three engine commands: training, evaluation and prediction.

One dataclass per command, composed of plain fields (model details live in
``so3pose.models.PoseNetConfig``; here only the model *name* and overrides are kept). The resolved
:class:`TrainConfig` is written to ``RUN/config.json`` and read back by ``evaluate``, ``predict``
and :class:`so3pose.Estimator`, so every field must stay JSON-serialisable.
"""

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from so3pose.errors import So3poseError

MODEL_CHOICES = ("small", "paper", "E", "E+F", "E+F+S", "baseline")
SCHEDULES = ("cyclic", "cosine")
DEVICES = ("auto", "cpu", "cuda")


@dataclass
class TrainConfig:
    """Everything ``so3pose train`` needs; saved resolved as ``RUN/config.json``.

    Exactly one of ``epochs``, ``minutes`` and ``steps`` bounds the training (``epochs`` = 10
    when none is given).
    """

    data: list[str]
    """BOP dataset folders to train on (their training splits are used)."""
    out: str
    """Run folder (config, keypoints, model points, checkpoints, log)."""
    model: str = "small"
    """Model name for ``so3pose.models.build_model``."""
    model_overrides: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments for ``build_model`` (e.g. a tiny model in tests)."""
    obj_ids: list[int] | None = None
    """Objects to learn (BOP obj_id); ``None``: every object of the datasets' models_info."""
    train_splits: list[str] | None = None
    """Splits to train on; ``None``: every split folder whose name starts with ``train``."""
    val_split: str | None = None
    """Split of the first dataset used for validation losses (``None``: no validation)."""
    epochs: int | None = None
    minutes: float | None = None
    steps: int | None = None
    batch_size: int = 4
    """Batch size per process (DDP: per rank)."""
    n_points: int | None = None
    """Points sampled per frame; ``None``: 12800 for ``paper``, 1024 otherwise."""
    n_keypoints: int = 8
    image_scale: float = 1.0
    """Resize the RGB image by this factor before the network (points keep full resolution)."""
    depth_fill: bool = False
    """Fill depth holes (morphological completion) before sampling points."""
    drop_plane: bool = True
    """Sample the points off each frame's dominant plane (the table): on tabletop frames most
    points then fall on the objects (``so3pose.data.sampling``); inference uses the run's
    setting."""
    lr_schedule: str = "cyclic"
    """``cyclic`` (triangular, FFB6D) or ``cosine``."""
    lr_min: float = 1e-5
    lr_max: float = 1e-3
    n_cycles: int = 3
    """Triangular cycles over the whole training (FFB6D: step_size_up = total / 6)."""
    weight_decay: float = 0.0
    device: str = "auto"
    workers: int = 2
    seed: int = 0
    init: str | None = None
    """Start from the weights of this checkpoint (a run folder or a ``.pt``; fine-tuning): same
    model config, objects and keypoints. Optimizer, schedule and step start afresh."""
    augment: bool = True
    amp: bool = True
    """Mixed precision on CUDA (ignored on CPU)."""
    ckpt_every: int = 200
    """Write ``last.pt`` every this many steps (and at every epoch end)."""
    val_every: int | None = None
    """Validate every this many steps; ``None``: at every epoch end."""
    max_val_frames: int = 200

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`So3poseError` naming the offending option."""
        if not self.data:
            raise So3poseError("--data: give at least one BOP dataset folder")
        if self.model not in MODEL_CHOICES:
            raise So3poseError(f"--model {self.model!r}: choose one of {', '.join(MODEL_CHOICES)}")
        bounds = [x is not None for x in (self.epochs, self.minutes, self.steps)]
        if sum(bounds) > 1:
            raise So3poseError("give only one of --epochs, --minutes and --steps")
        if sum(bounds) == 0:
            self.epochs = 10
        for name in ("epochs", "steps", "batch_size", "n_keypoints", "ckpt_every", "n_cycles"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise So3poseError(f"--{name.replace('_', '-')} must be a positive integer")
        if self.minutes is not None and not self.minutes > 0:
            raise So3poseError("--minutes must be positive")
        if self.n_points is not None and self.n_points < 16:
            raise So3poseError("--points must be at least 16")
        if not 0 < self.image_scale <= 4:
            raise So3poseError("--image-scale must be in (0, 4]")
        if self.val_every is not None and self.val_every < 1:
            raise So3poseError("--val-every must be a positive integer")
        if self.lr_schedule not in SCHEDULES:
            raise So3poseError(f"--lr-schedule {self.lr_schedule!r}: choose cyclic or cosine")
        if not 0 < self.lr_min <= self.lr_max:
            raise So3poseError("learning rates must satisfy 0 < lr_min <= lr_max")
        if self.device not in DEVICES:
            raise So3poseError(f"--device {self.device!r}: choose auto, cpu or cuda")
        if self.workers < 0:
            raise So3poseError("--workers must be >= 0")
        if self.obj_ids is not None and (not self.obj_ids or min(self.obj_ids) < 1):
            raise So3poseError("--obj-ids must be positive BOP object ids")

    @property
    def resolved_n_points(self) -> int:
        if self.n_points is not None:
            return self.n_points
        return 12800 if self.model == "paper" else 1024

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> "TrainConfig":
        """Build from a dict (e.g. ``RUN/config.json``), ignoring unknown keys."""
        names = {f.name for f in dataclasses.fields(cls)}
        try:
            return cls(**{k: v for k, v in d.items() if k in names})
        except TypeError as e:
            raise So3poseError(f"{source}: not a so3pose training config ({e})") from None


@dataclass
class EvalConfig:
    """Everything ``so3pose evaluate`` needs."""

    run: str
    """Run folder or checkpoint file."""
    dataset: str
    out: str
    split: str = "test"
    targets: str | None = None
    """BOP targets json; ``None``: the split's (``bop.default_targets``) when present."""
    icp: bool = False
    search: bool = False
    """Model-based multi-start ICP after the network (``so3pose.geometry.pose_search``)."""
    oracle: bool = False
    """Feed ground-truth labels and offsets through voting and fitting (no network)."""
    device: str = "auto"
    backend: str = "torch"
    """Network runtime: ``torch`` or ``onnx`` (ONNX Runtime, CPU; ``so3pose.runtime_onnx``)."""
    onnx: str | None = None
    """Exported ONNX file for ``backend="onnx"`` (None: exported on first use)."""
    workers: int = 0
    n_overlays: int = 4
    symmetric_ids: list[int] | None = None
    max_frames: int | None = None
    points: int | None = None
    """Points sampled per frame; ``None``: the training run's ``n_points``."""
    drop_plane: bool | None = None
    """Sample off the dominant plane; ``None``: as the training run (runs before this option:
    off)."""


@dataclass
class PredictConfig:
    """Everything ``so3pose predict`` needs."""

    run: str
    rgb: str
    depth: str
    K: tuple[float, float, float, float]
    """fx, fy, cx, cy in pixels."""
    out: str
    depth_scale: float = 1.0
    """Millimetres per raw depth unit, as BOP's ``depth_scale`` (metres = raw * S / 1000)."""
    icp: bool = False
    search: bool = False
    """Model-based multi-start ICP after the network (``so3pose.geometry.pose_search``)."""
    overlay: str | None = None
    device: str = "auto"
    backend: str = "torch"
    """Network runtime: ``torch`` or ``onnx`` (ONNX Runtime, CPU; ``so3pose.runtime_onnx``)."""
    onnx: str | None = None
    """Exported ONNX file for ``backend="onnx"`` (None: exported on first use)."""
    points: int | None = None
    """Points sampled per frame; ``None``: the training run's ``n_points``."""
    drop_plane: bool | None = None
    """Sample off the dominant plane; ``None``: as the training run (runs before this option:
    off)."""
