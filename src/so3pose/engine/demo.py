"""``so3pose demo``: the embedded demo end to end (render, [train], evaluate three ways).

Folder layout under ``--out`` (default ``./so3pose_demo``)::

    data/                      BOP dataset of the procedural demo objects (``so3pose synth``)
      models/                  the demo meshes (mm) + models_info.json
      test/, train/            rendered splits; ``<split>/.demo_done.json`` marks a finished split
    runs/small_<M>min/         run folder of ``--train-minutes M`` (``.demo_done.json`` when done)
    eval/<model>/{no_icp,icp,search}/      ``so3pose evaluate`` outputs (results CSV,
                               report.json, table.txt, accuracy.png, overlays/, evaluate.log)

A split (or a training run) is reused on the next run only when its completion marker exists
and records the same settings; an interrupted render resumes image by image (``synth``), an
interrupted training resumes from its last checkpoint.

The shipped checkpoint lives inside the package (``so3pose/assets/demo_small.pt``), is found
with :mod:`importlib.resources` and loaded with ``torch.load(weights_only=True)`` (through
:class:`so3pose.Estimator`). ``assets/demo_small.json`` records how it was trained.
"""

import contextlib
import io
import json
import os
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from so3pose.errors import So3poseError

ASSET_CHECKPOINT = "demo_small.pt"
ASSET_INFO = "demo_small.json"
MARKER = ".demo_done.json"
MARKER_VERSION = 2

DEMO_SIZE = (240, 320)
"""(H, W) of the demo renders: LineMOD intrinsics scaled by 1/2 (what ``small`` is meant for)."""
TEST_SEED = 1
TRAIN_SEED = 0
DEFAULT_TRAIN_IMAGES = 1500

TRAIN_RECIPE: dict[str, Any] = dict(
    model="small", batch_size=4, n_points=1024, image_scale=0.5, lr_schedule="cosine", workers=1
)
"""Training settings of ``--train-minutes`` (and of the shipped checkpoint, see docs)."""


@dataclass
class SplitSpec:
    """Settings of one rendered demo split (what the completion marker records)."""

    split: str
    n_images: int
    seed: int
    height: int = DEMO_SIZE[0]
    width: int = DEMO_SIZE[1]
    objects_per_image: tuple[int, int] = (3, 5)
    noise: bool = True
    rotations: str = "uniform"
    distance: tuple[float, float] = (0.35, 0.8)
    """Camera distance range, metres: closer than synth's 0.4-1.5 m default so that about 14 %
    of the sampled points lie on objects (7 % at 0.4-1.5 m: too few to learn offsets quickly)."""
    objects: str = "demo"
    """``demo`` or a BOP models folder (the studies render the LM-O meshes)."""
    distractors: str | None = None
    """BOP models folder of clutter objects (not in the ground truth), or ``None``."""
    n_distractors: tuple[int, int] = (0, 3)
    """Clutter objects per image (with ``distractors``), drawn in this range."""
    occluders: tuple[int, int] = (0, 0)
    """``SynthConfig.occluders``: clutter objects set in front of ground-truth ones."""
    appearance: str = "basic"
    """``SynthConfig.appearance``: ``basic`` or ``photo``."""
    placement: str = "cluster"
    """``SynthConfig.placement``: ``cluster`` or ``desk`` (touching, some stacked)."""
    sensor: str = "gaussian"
    """``SynthConfig.sensor``: depth noise model with ``noise``, ``gaussian`` or
    ``structured-light``."""
    elevation: tuple[float, float] = (20.0, 80.0)
    """``SynthConfig.elevation``: the camera's elevation above the table, degrees."""


_STAMPED_IF_CHANGED = {
    "n_distractors": (0, 3),
    "occluders": (0, 0),
    "appearance": "basic",
    "placement": "cluster",
    "sensor": "gaussian",
    "elevation": (20.0, 80.0),
}
"""SplitSpec fields added after marker version 2: stamped only when they differ from these
defaults, so that the splits rendered before them stay valid caches."""


def _stamp(spec: SplitSpec) -> dict[str, Any]:
    doc = asdict(spec)
    for key, default in _STAMPED_IF_CHANGED.items():
        if doc[key] == default:
            del doc[key]
    return {"version": MARKER_VERSION, **doc}


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _marker_matches(path: Path, doc: dict[str, Any]) -> bool:
    try:
        return json.loads(path.read_text()) == json.loads(json.dumps(doc, sort_keys=True))
    except (OSError, ValueError):
        return False


def ensure_split(data_dir: Path, spec: SplitSpec, progress: bool = True) -> bool:
    """Render a demo split into ``data_dir`` unless a matching completion marker exists.

    Returns:
        True when the split was reused as it was, False when (some of) it was rendered.
    """
    from so3pose.data.synth import SynthConfig, synthesize

    marker = data_dir / spec.split / MARKER
    stamp = _stamp(spec)
    if _marker_matches(marker, stamp):
        return True
    marker.unlink(missing_ok=True)
    cfg = SynthConfig(
        split=spec.split,
        n_images=spec.n_images,
        height=spec.height,
        width=spec.width,
        objects_per_image=spec.objects_per_image,
        seed=spec.seed,
        rotations=spec.rotations,
        noise=spec.noise,
        distance=spec.distance,
        n_distractors=spec.n_distractors,
        occluders=spec.occluders,
        appearance=spec.appearance,
        placement=spec.placement,
        sensor=spec.sensor,
        elevation=spec.elevation,
    )
    synthesize(spec.objects, data_dir, cfg, distractors=spec.distractors, progress=progress)
    _write_json(marker, stamp)
    return False


def shipped_checkpoint() -> Path | None:
    """Path of the checkpoint shipped in the package, or ``None`` when this install has none."""
    ref = resources.files("so3pose").joinpath("assets", ASSET_CHECKPOINT)
    if not ref.is_file():
        return None
    # Installed as a plain folder (wheel or editable): the traversable is a real path.
    return Path(str(ref))


def shipped_info() -> dict[str, Any]:
    """The training record of the shipped checkpoint (``assets/demo_small.json``), or ``{}``."""
    ref = resources.files("so3pose").joinpath("assets", ASSET_INFO)
    if not ref.is_file():
        return {}
    try:
        return json.loads(ref.read_text())
    except ValueError:
        return {}


def train_demo_model(
    data_dir: Path,
    run_dir: Path,
    minutes: float,
    device: str = "auto",
    seed: int = 0,
    model: str | None = None,
    split: str = "train",
) -> Path:
    """Train a model (``TRAIN_RECIPE``'s ``small`` unless ``model`` names another) from scratch
    for ``minutes`` on ``data_dir``'s ``split`` (resumable).

    Returns:
        The run folder (reused as it is when a finished run with the same settings is there).
    """
    from so3pose.config import TrainConfig
    from so3pose.engine import RunPaths
    from so3pose.engine.train import train

    recipe = dict(TRAIN_RECIPE)
    if model is not None:
        recipe["model"] = model
    stamp = {"version": MARKER_VERSION, "minutes": minutes, "seed": seed, "split": split, **recipe}
    marker = run_dir / MARKER
    if _marker_matches(marker, stamp) and RunPaths(run_dir).last.is_file():
        return run_dir
    cfg = TrainConfig(
        data=[str(data_dir)],
        out=str(run_dir),
        train_splits=[split],
        minutes=minutes,
        device=device,
        seed=seed,
        **recipe,
    )
    train(cfg, resume=RunPaths(run_dir).last.is_file())
    _write_json(marker, stamp)
    return run_dir


MODES = ("no_icp", "icp", "search")
"""Evaluation modes of the demo: the network's poses, + ICP, + the model-based pose search."""
MODE_TITLES = {"no_icp": "network", "icp": "network + ICP", "search": "network + search"}


def evaluate_modes(
    checkpoint: Path,
    data_dir: Path,
    out_dir: Path,
    device: str = "auto",
    n_overlays: int = 4,
    split: str = "test",
    modes: tuple[str, ...] = MODES,
    points: int | None = None,
    names: dict[int, str] | None = None,
    jobs: int = 1,
) -> dict[str, dict[str, Any]]:
    """``so3pose evaluate`` of each mode (see :data:`MODES`) in one pass over the split.

    ``points``: points sampled per frame (``None``: as the checkpoint was trained); ``jobs``:
    processes sharing the frames (``EvalConfig.jobs``; the same results for every count).

    The per-object tables ``evaluate`` prints go to ``<out>/<mode>/evaluate.log`` (progress bars
    stay on stderr). Overlays of the first mode's estimates go to ``<out>/<mode>/overlays/``:
    ground truth and estimate side by side, each at least 640x480 (the renders enlarged), with
    the objects' ``names`` in a legend (``so3pose.viz.compare_overlay``). Returns
    ``{mode: report}`` (DESIGN §6 report dicts).
    """
    from so3pose.config import EvalConfig
    from so3pose.engine.evaluate import evaluate_modes as run_modes

    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise So3poseError(f"unknown evaluation modes {unknown}; choose from {list(MODES)}")
    cfg = EvalConfig(run=str(checkpoint), dataset=str(data_dir), out=str(out_dir), split=split,
                     device=device, n_overlays=0, points=points, jobs=jobs)  # fmt: skip
    flags = {m: {"icp": m == "icp", "search": m == "search"} for m in modes}
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        reports = run_modes(cfg, flags)
    for mode in modes:
        (out_dir / mode / "evaluate.log").write_text(buf.getvalue())
    if n_overlays > 0 and modes:
        _write_overlays(checkpoint, data_dir, split, out_dir / modes[0], n_overlays, names)
    return reports


def _write_overlays(checkpoint, data_dir, split, mode_dir: Path, n: int, names) -> None:
    """Overlays of a mode's results CSV on the first ``n`` images (``viz``)."""
    from so3pose.data import bop
    from so3pose.estimator import Estimator
    from so3pose.viz import overlays_from_results

    csv = next(Path(mode_dir).glob("*.csv"))
    model_points = Estimator.from_checkpoint(checkpoint, device="cpu").model_points
    title = f"estimate: {MODE_TITLES.get(Path(mode_dir).name, Path(mode_dir).name)}"
    overlays_from_results(data_dir, split, bop.read_results_csv(csv), model_points,
                          Path(mode_dir) / "overlays", n, names, title)  # fmt: skip


def format_demo_table(
    reports: dict[str, dict[str, Any]], symmetric_ids=(), names: dict[int, str] | None = None
) -> str:
    """Per-object ADD-S AUC, ADD(-S) AUC and ADD(-S)-0.1d of each mode (percent), modes in the
    order of :data:`MODES`."""
    sym = {int(s) for s in symmetric_ids}
    names = names or {}
    modes = [m for m in MODES if m in reports]
    keys = ("adds_auc", "add_s_auc", "add_s_01d")
    cols = ("ADD-S AUC", "ADD(-S)AUC", "ADD(-S).1d")
    width = 11
    group = 3 * width
    head1 = f"{'':<16}{'':>5}" + "".join(f"{MODE_TITLES[m]:^{group}}" for m in modes)
    head2 = f"{'Object':<16}{'n':>5}" + "".join(f"{c:>{width}}" for c in cols * len(modes))
    rule = "-" * len(head2)
    first = reports[modes[0]]

    def row(label: str, n: int, entries: list[dict]) -> str:
        vals = [float(e[k]) for e in entries for k in keys]
        return f"{label:<16}{n:>5}" + "".join(f"{v:>{width}.2f}" for v in vals)

    lines = [head1, head2, rule]
    for key, ra in first["per_object"].items():
        obj_id = int(key)
        label = f"{obj_id:02d} {names.get(obj_id, '')}".rstrip() + ("*" if obj_id in sym else "")
        lines.append(row(label, int(ra["n"]), [reports[m]["per_object"][key] for m in modes]))
    lines.append(rule)
    lines.append(row("Mean", int(first["mean"]["n"]), [reports[m]["mean"] for m in modes]))
    lines.append(row("All", int(first["mean"]["n"]), [reports[m]["all"] for m in modes]))
    lines.append(
        "AUC: VOCap on [0, 0.1 m]; .1d: ADD(-S) < 0.1 x diameter; *: symmetric (ADD-S in ADD(-S));"
        "\nnetwork: the learned poses (scene network, + stage-2 crop network where the checkpoint"
        " has one);\nsearch: model-based multi-start ICP on the depth image (not the network alone)"
    )
    return "\n".join(lines)


def export_checkpoint(
    run: str | Path, dst_dir: str | Path, record: dict[str, Any], run_dir: str | Path | None = None
) -> Path:
    """Copy a run's checkpoint into ``dst_dir`` as the shipped demo asset, for inference only.

    Keeps the model config and weights and the inference metadata (object ids, keypoints, model
    points, diameters, symmetric ids, training config, step); drops the optimizer, scaler and
    RNG states. Writes ``demo_small.pt`` and ``demo_small.json`` (``record``: how it was trained,
    plus the ``config.json``, keypoints and models_info of ``run_dir``, default the run folder
    of ``run``), both atomically.

    Returns:
        The written checkpoint path.
    """
    import torch

    from so3pose.engine.checkpoint import atomic_torch_save, load_checkpoint, resolve_checkpoint

    src = resolve_checkpoint(run)
    ckpt = load_checkpoint(src)
    for key in ("optimizer", "scaler", "scheduler", "rng"):
        ckpt[key] = None
    dst_dir = Path(dst_dir)
    dst_dir.mkdir(parents=True, exist_ok=True)
    dst = dst_dir / ASSET_CHECKPOINT
    atomic_torch_save(ckpt, dst)
    run_dir = Path(run_dir) if run_dir is not None else src.parent.parent
    doc: dict[str, Any] = {"source": str(src), "step": ckpt.get("step"), **record}
    for name in ("config.json", "keypoints.json", "models_info.json"):
        if (run_dir / name).is_file():
            doc[name.removesuffix(".json")] = json.loads((run_dir / name).read_text())
    _write_json(dst_dir / ASSET_INFO, doc)
    torch.load(dst, weights_only=True)  # what the demo does: must load
    return dst
