"""Configurations of the engine commands: training (stage 1 and 2), evaluation and prediction.

One dataclass per command (``so3pose train --stage 2`` has its own, :class:`CropTrainConfig`),
composed of plain fields (model details live in ``so3pose.models.PoseNetConfig``; here only the
model *name* and overrides are kept). The resolved
:class:`TrainConfig` is written to ``RUN/config.json`` and read back by ``evaluate``, ``predict``
and :class:`so3pose.Estimator`, so every field must stay JSON-serialisable.

These classes are also the one definition of the ``train`` / ``evaluate`` / ``predict`` options:
``so3pose.commands._dataclass_args`` makes one option per field, its help the docstring under the
field, its flag and choices from ``metadata["cli"]`` (:func:`cli`).
"""

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

from so3pose.errors import So3poseError

SCHEDULES = ("cyclic", "cosine")
"""Learning-rate schedules of :class:`so3pose.engine.schedule.LRSchedule`."""
DEVICES = ("auto", "cpu", "cuda")
"""Device names of :func:`so3pose.engine.distributed.resolve_device`."""


def model_names() -> tuple[str, ...]:
    """The model names of :func:`so3pose.models.build_model` (imports the model code)."""
    from so3pose.models import MODEL_NAMES

    return MODEL_NAMES


def backend_names() -> tuple[str, ...]:
    """The network runtimes of :func:`so3pose.runtime_onnx.load_estimator`."""
    from so3pose.runtime_onnx import BACKENDS

    return tuple(BACKENDS)


def crop_candidates() -> tuple[str, ...]:
    """The crop-network names of :func:`so3pose.models.crop_nets.make_crop_net`."""
    from so3pose.models.crop_nets import CANDIDATES

    return tuple(CANDIDATES)


def _require_probability(cfg: Any, name: str) -> None:
    """Raise :class:`So3poseError` naming field ``name`` unless it lies in [0, 1]."""
    value = getattr(cfg, name)
    if not 0.0 <= value <= 1.0:
        raise So3poseError(f"--{name.replace('_', '-')} {value}: a probability in [0, 1]")


def _require_positive_ints(cfg: Any, names: tuple[str, ...]) -> None:
    """Raise :class:`So3poseError` naming the first field of ``names`` that is set (not None)
    but not a positive integer."""
    for name in names:
        value = getattr(cfg, name)
        if value is not None and (not isinstance(value, int) or value < 1):
            raise So3poseError(f"--{name.replace('_', '-')} must be a positive integer")


def cli(**options: Any) -> dict[str, Any]:
    """``field(metadata=cli(flag=..., metavar=..., choices=..., group=...))``: how a field looks
    on the command line (``so3pose.commands._dataclass_args``)."""
    return {"cli": options}


def default_n_points(model: str) -> int:
    """Points per frame a run of ``model`` trains on (and its checkpoint runs at) by default."""
    return 12800 if model == "paper" else 1024


@dataclass
class TrainConfig:
    """Everything ``so3pose train`` needs; saved resolved as ``RUN/config.json``.

    Exactly one of ``epochs``, ``minutes`` and ``steps`` bounds the training (``epochs`` = 10
    when none is given).
    """

    data: list[str] = field(metadata=cli(metavar="DIR"))
    """BOP dataset folders to train on (their training splits are used)."""
    out: str = field(metadata=cli(metavar="RUN"))
    """Run folder to write (config, keypoints, model points, checkpoints, log)."""
    model: str = field(default="small", metadata=cli(choices=model_names))
    """Model name for ``so3pose.models.build_model``."""
    model_overrides: dict[str, Any] = field(default_factory=dict, metadata=cli(flag="--model-arg"))
    """Override a field of the model config (``so3pose.models.PoseNetConfig``), e.g.
    ``head_hidden=16``."""
    obj_ids: list[int] | None = None
    """Comma-separated objects to learn (BOP obj_id); ``None``: every object of the datasets'
    models_info."""
    train_splits: list[str] | None = field(
        default=None, metadata=cli(flag="--split", metavar="NAME")
    )
    """Splits to train on; ``None``: every split folder whose name starts with ``train``."""
    val_split: str | None = field(default=None, metadata=cli(metavar="NAME"))
    """Split of the first dataset used for validation losses (``None``: no validation)."""
    epochs: int | None = field(default=None, metadata=cli(group="budget"))
    """Passes over the training frames (10 when none of epochs, minutes, steps is given)."""
    minutes: float | None = field(default=None, metadata=cli(group="budget"))
    """Wall-clock training budget, minutes (stage 2: CPU time, see below)."""
    steps: int | None = field(default=None, metadata=cli(group="budget"))
    """Optimizer steps to train."""
    batch_size: int = 4
    """Batch size per process (DDP: per rank)."""
    n_points: int | None = field(default=None, metadata=cli(flag="--points", metavar="N"))
    """Points sampled per frame; ``None``: 12800 for ``paper``, 1024 otherwise."""
    n_keypoints: int = 8
    """Keypoints per object (farthest-point sampled on the model surface), plus the centre."""
    image_scale: float = 1.0
    """Resize the RGB image by this factor before the network (points keep full resolution)."""
    depth_fill: bool = False
    """Fill depth holes (morphological completion) before sampling points (as the paper on
    YCB-V)."""
    drop_plane: bool = True
    """Sample the points off each frame's dominant plane (the table): on tabletop frames most
    points then fall on the objects (``so3pose.data.sampling``); inference uses the run's
    setting."""
    lr_schedule: str = field(default="cyclic", metadata=cli(choices=SCHEDULES))
    """``cyclic`` (triangular, FFB6D) or ``cosine``."""
    lr_min: float = 1e-5
    """Lowest learning rate of the schedule."""
    lr_max: float = 1e-3
    """Highest learning rate of the schedule."""
    n_cycles: int = 3
    """Triangular cycles over the whole training (FFB6D: step_size_up = total / 6)."""
    weight_decay: float = 0.0
    """L2 weight decay of Adam."""
    device: str = field(default="auto", metadata=cli(choices=DEVICES))
    """``auto``: CUDA when available, else the CPU."""
    workers: int = 2
    """Data-loading processes."""
    seed: int = 0
    """Seed of the initial weights, the frame order, point sampling and augmentation."""
    init: str | None = field(default=None, metadata=cli(metavar="RUN_OR_PT"))
    """Start from the weights of this checkpoint (a run folder or a ``.pt``; fine-tuning): same
    model config, objects and keypoints. Optimizer, schedule and step start afresh."""
    augment: bool = True
    """Colour and depth augmentation of the training frames."""
    rgb_dropout: float = field(default=0.0, metadata=cli(metavar="P"))
    """With ``augment``: probability that a training frame's colour image is replaced by flat
    grey, so that the network learns to find the objects from the depth alone (depth transfers
    from renders to real cameras better than colour; 0: never)."""
    amp: bool = True
    """Mixed precision on CUDA (ignored on CPU)."""
    ckpt_every: int = field(default=200, metadata=cli(metavar="STEPS"))
    """Write ``last.pt`` every this many steps (and at every epoch end)."""
    val_every: int | None = field(default=None, metadata=cli(metavar="STEPS"))
    """Validate every this many steps; ``None``: at every epoch end."""
    max_val_frames: int = field(default=200, metadata=cli(metavar="N"))
    """Validation frames at most (the first ones of the validation split)."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`So3poseError` naming the offending option."""
        if not self.data:
            raise So3poseError("--data: give at least one BOP dataset folder")
        if self.model not in model_names():
            raise So3poseError(f"--model {self.model!r}: choose one of {', '.join(model_names())}")
        bounds = [x is not None for x in (self.epochs, self.minutes, self.steps)]
        if sum(bounds) > 1:
            raise So3poseError("give only one of --epochs, --minutes and --steps")
        if sum(bounds) == 0:
            self.epochs = 10
        _require_positive_ints(self, ("epochs", "steps", "batch_size", "n_keypoints",
                                      "ckpt_every", "n_cycles", "max_val_frames"))  # fmt: skip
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
        _require_probability(self, "rgb_dropout")
        if not self.weight_decay >= 0:
            raise So3poseError("--weight-decay must be >= 0")
        if self.workers < 0:
            raise So3poseError("--workers must be >= 0")
        if self.obj_ids is not None and (not self.obj_ids or min(self.obj_ids) < 1):
            raise So3poseError("--obj-ids must be positive BOP object ids")

    @property
    def resolved_n_points(self) -> int:
        return self.n_points if self.n_points is not None else default_n_points(self.model)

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
class CropTrainConfig:
    """Everything ``so3pose train --stage 2`` needs (the crop network of :mod:`so3pose.stage2`);
    saved resolved as ``RUN/stage2/config.json``.

    The network learns per-point keypoint offsets on object-centred crops of the ground-truth
    instances of the training splits (:mod:`so3pose.data.crop_cache`), with stage-1-like
    segmentation errors. Exactly one of ``minutes`` and ``steps`` bounds the training
    (``minutes`` = 25 when neither is given). The fields shared with :class:`TrainConfig` have
    its flags.
    """

    data: list[str] = field(metadata=cli(metavar="DIR"))
    """BOP dataset folders: crops of their training splits; held-out crops of the first one's
    ``val_split``."""
    out: str = field(metadata=cli(metavar="RUN"))
    """Run folder: the training state goes to ``RUN/stage2/``, the stage-2 file to
    ``RUN/stage2.pt``."""
    candidate: str = field(default="canon", metadata=cli(choices=crop_candidates))
    """Crop network (``so3pose.models.crop_nets``): ``canon`` (equivariant frame + plain
    network), ``vn`` (VN encoder + E2I + equivariant head) or ``plain`` (not equivariant)."""
    obj_ids: list[int] | None = None
    """Objects to learn; ``None``: every object of the datasets' models_info."""
    part: str | None = field(default=None, metadata=cli(metavar="NAME"))
    """Train a further crop network beside the run's others, e.g. for one hard object
    (``--obj-ids 4 --part mug``): its state goes to ``RUN/stage2-NAME/`` and ``RUN/stage2.pt``
    holds it with the others; each object is re-predicted by the network trained for the
    fewest objects that include it. ``None``: the run's main crop network (``RUN/stage2/``)."""
    train_splits: list[str] | None = field(
        default=None, metadata=cli(flag="--split", metavar="NAME")
    )
    """Splits to cut training crops from; ``None``: every split folder whose name starts with
    ``train``."""
    val_split: str | None = field(default=None, metadata=cli(metavar="NAME"))
    """Held-out split of the first dataset, scored at every evaluation (``None``: ``test``
    when the dataset has it, else no held-out score)."""
    minutes: float | None = field(default=None, metadata=cli(group="budget"))
    """Budget in CPU minutes of this process spent in training steps (``time.process_time``:
    all threads; evaluations and crop caches not counted)."""
    steps: int | None = field(default=None, metadata=cli(group="budget"))
    """Optimizer steps to train (instead of ``minutes``)."""
    batch_size: int = 16
    """Crops per step."""
    n_points: int = field(default=128, metadata=cli(flag="--points", metavar="N"))
    """Points drawn per crop per step (also at inference)."""
    store: int = field(default=256, metadata=cli(metavar="N"))
    """Points stored per crop in the crop caches."""
    crops_per_instance: int = 2
    """Training crops cut per ground-truth instance (each with its own segmentation error)."""
    seg_noise: int = field(default=2, metadata=cli(metavar="PX"))
    """Segmentation errors of the training crops: the visible mask eroded or dilated by up to
    this many pixels."""
    n_keypoints: int = 8
    """Keypoints per object (farthest-point sampled on the model surface), plus the centre."""
    lr: float = 1e-3
    """Learning rate of Adam (constant)."""
    eval_every: float = field(default=4.0, metadata=cli(metavar="MIN"))
    """CPU minutes between evaluations; each writes the held-out score, the training state and
    ``RUN/stage2.pt``."""
    eval_stride: int = field(default=2, metadata=cli(metavar="N"))
    """Score every N-th held-out crop at the evaluations."""
    rgb_dropout: float = field(default=0.0, metadata=cli(metavar="P"))
    """Probability that a training crop's colours are replaced by flat grey (its own random
    stream: 0 changes no other draw), so that the crop network reads the rotation from the
    geometry alone when colour is missing or misleading (meshes without texture)."""
    threads: int = 1
    """torch CPU threads (the budget counts the CPU time of all of them)."""
    seed: int = 0
    """Seed of the initial weights, the crop draws of each step and the colour jitter."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`So3poseError` naming the offending option; no budget: 25 minutes."""
        if self.minutes is not None and self.steps is not None:
            raise So3poseError("give only one of --minutes and --steps")
        if self.minutes is None and self.steps is None:
            self.minutes = 25.0
        if not self.data:
            raise So3poseError("--data: give at least one BOP dataset folder")
        if self.candidate not in crop_candidates():
            raise So3poseError(
                f"--candidate {self.candidate!r}: choose one of {', '.join(crop_candidates())}"
            )
        _require_positive_ints(self, ("steps", "batch_size", "n_points", "store",
                                      "crops_per_instance", "n_keypoints", "eval_stride",
                                      "threads"))  # fmt: skip
        for name in ("minutes", "lr", "eval_every"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise So3poseError(f"--{name.replace('_', '-')} must be positive")
        if self.n_points > self.store:
            raise So3poseError(f"--points {self.n_points}: must be at most --store {self.store}")
        if self.seg_noise < 0:
            raise So3poseError("--seg-noise must be >= 0")
        _require_probability(self, "rgb_dropout")
        if self.obj_ids is not None and (not self.obj_ids or min(self.obj_ids) < 1):
            raise So3poseError("--obj-ids must be positive BOP object ids")
        if self.part is not None and (
            not re.fullmatch(r"[a-z0-9][a-z0-9_-]{0,31}", self.part) or self.part == "main"
        ):
            raise So3poseError(f"--part {self.part!r}: a name of lower-case letters, digits, "
                               "'-' and '_' (up to 32), other than 'main'")  # fmt: skip

    @property
    def part_name(self) -> str:
        """The crop network's name in the stage-2 file (``main`` without ``--part``)."""
        return self.part or "main"  # so3pose.stage2.MAIN_PART (that module imports torch)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(kw_only=True)
class RuntimeOptions:
    """Where and how the network runs, and the refinement after it (``evaluate``, ``predict``)."""

    icp: bool = False
    """Refine the poses with ICP against the observed points."""
    search: bool = False
    """Model-based pose search after the network: ICP from 1024 rotations about the estimated
    centre, scored on the depth image (``so3pose.geometry.pose_search``)."""
    device: str = field(default="auto", metadata=cli(choices=DEVICES))
    """``auto``: CUDA when available, else the CPU (the ``onnx`` backend runs on the CPU)."""
    backend: str = field(default="torch", metadata=cli(choices=backend_names))
    """Network runtime: ``torch`` or ``onnx`` (ONNX Runtime, CPU; ``so3pose.runtime_onnx``;
    needs ``pip install -e ".[export]"``)."""
    onnx: str | None = field(default=None, metadata=cli(metavar="FILE"))
    """With ``--backend onnx``: a file from ``so3pose export`` (``None``: exported on first use;
    the first frame's time then includes the export)."""
    points: int | None = field(default=None, metadata=cli(metavar="N"))
    """Points sampled per frame (``None``: the training run's ``n_points``); more run the network
    in passes over disjoint samples of the training count, at proportional network time."""
    drop_plane: bool | None = None
    """Sample the points off the frame's dominant plane, the table (``None``: as the training
    run; runs made before this option: off)."""
    stage2: bool = True
    """Run the stage-2 crop network of the checkpoint when it has one (``<run>/stage2.pt`` or
    ``<name>.stage2.pt``; ``so3pose.stage2``)."""
    stage2_draws: int | None = field(default=None, metadata=cli(metavar="N"))
    """Independent draws of each object's crop points through the stage-2 network, their votes
    averaged (``None``: the stage's default, ``so3pose.stage2.DEFAULT_DRAWS``); more draws
    cost proportional crop-network time."""
    compile: bool = False
    """Run the VN edge convolutions as compiled kernels (``torch.compile``,
    ``so3pose.nn.compiled``): faster frames once compiled; needs a C++ compiler, the first
    frames pay the compilation (torch backend)."""
    max_depth: float | None = field(default=None, metadata=cli(metavar="M"))
    """Depth beyond this many metres counts as missing (the working volume: a real camera sees
    the room behind the table, which takes points from the objects); ``None``: all depth."""


@dataclass
class EvalConfig(RuntimeOptions):
    """Everything ``so3pose evaluate`` needs."""

    run: str
    """Run folder or checkpoint file."""
    dataset: str = field(metadata=cli(metavar="DIR"))
    """BOP dataset folder."""
    out: str = field(metadata=cli(metavar="DIR"))
    """Output folder (results CSV, report.json, table.txt, accuracy.png, overlays/)."""
    split: str = "test"
    """Split of the dataset to evaluate."""
    targets: str | None = field(default=None, metadata=cli(metavar="FILE"))
    """BOP targets json; ``None``: the split's (``<split>_targets_bop19.json``, or
    ``test_targets_bop19.json`` for a ``test*`` split) when present."""
    oracle: bool = False
    """Feed ground-truth labels and offsets through voting and fitting (no network: checks all
    but the network)."""
    workers: int = 0
    """Data-loading processes."""
    jobs: int = 1
    """Processes that evaluate frames in parallel, sharing this process's torch threads (at
    least one each); frames are independent, so the results are the same for every count."""
    n_overlays: int = field(default=4, metadata=cli(flag="--overlays", metavar="N"))
    """Overlay images of the first N frames."""
    symmetric_ids: list[int] | None = None
    """Comma-separated object ids scored with ADD-S (``None``: the symmetric objects of
    models_info)."""
    max_frames: int | None = field(default=None, metadata=cli(metavar="N"))
    """Evaluate only the first N frames."""
    grey: bool = False
    """Replace every colour image by flat grey (128 of 255, the grey of ``--rgb-dropout``):
    scores a model on its depth alone."""


@dataclass
class PredictConfig(RuntimeOptions):
    """Everything ``so3pose predict`` needs."""

    run: str
    """Run folder or checkpoint file."""
    rgb: str = field(metadata=cli(metavar="FILE"))
    """8-bit colour image."""
    depth: str = field(metadata=cli(metavar="FILE"))
    """Depth image (16-bit PNG of raw units, or ``.npy``)."""
    K: tuple[float, float, float, float] = field(metadata=cli(metavar="fx,fy,cx,cy"))
    """Intrinsics in pixels."""
    out: str = field(metadata=cli(metavar="poses.json"))
    """Output JSON of the poses."""
    depth_scale: float = field(default=1.0, metadata=cli(metavar="S"))
    """Millimetres per raw depth unit, as BOP's ``depth_scale``: metres = raw * S / 1000 (1 for
    mm PNGs, 0.1 for YCB-Video, 1000 for ``.npy`` in metres)."""
    overlay: str | None = field(default=None, metadata=cli(metavar="out.png"))
    """Also write an overlay image of the poses."""
