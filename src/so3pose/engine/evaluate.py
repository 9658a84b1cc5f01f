"""``so3pose evaluate``: a trained model (or the oracle) over a BOP split.

Writes into ``--out``:
    ``so3pose_<dataset>-<split>.csv``  BOP results (per-image time in s), rewritten atomically
                                       every ``FLUSH_EVERY`` frames while it runs (streaming);
    ``report.json``                    the score report (``so3pose.scoring``, DESIGN §6);
    ``table.txt``                      the per-object table (also printed);
    ``accuracy.png``                   accuracy vs threshold for ADD-S and ADD(-S);
    ``overlays/<scene>_<im>.png``      ground truth (left) and estimates (right), first frames;
    ``eval_config.json``               the resolved evaluation settings.

Time per image: network forward + voting + fitting (+ ICP or search) of that image, excluding
data loading; CUDA is synchronised before the clock is read. :func:`evaluate_modes` scores
several refinements in one pass (the demo: network, + ICP, + search), each into its folder.

Masks: the network's evaluation reads no ``mask_visib/`` (real test splits often have none);
``--oracle`` builds its labels from them and stops with one line naming a missing folder.
A frame that cannot be used is skipped; each kind of reason is printed once at the end with
its count and first file, e.g. ``12 frames skipped: mask file not found (first: <path>)``.
"""

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from so3pose.blas import one_blas_thread
from so3pose.config import EvalConfig
from so3pose.engine.logging_utils import write_json_atomic
from so3pose.errors import So3poseError

FLUSH_EVERY = 25


def _targets_path(cfg: EvalConfig) -> Path | None:
    from so3pose.data import bop

    if cfg.targets is not None:
        if not Path(cfg.targets).is_file():
            raise So3poseError(f"--targets: file not found: {cfg.targets}")
        return Path(cfg.targets)
    return bop.default_targets(cfg.dataset, cfg.split)


def _overlay(batch: dict[str, Any], poses, est) -> np.ndarray:
    from so3pose.viz import draw_overlay

    rgb = (batch["rgb"][0].permute(1, 2, 0).cpu().numpy() * 255.0).round().astype(np.uint8)
    K = batch["K"][0].cpu().numpy().astype(np.float64)
    gt = [(g.obj_id, g.R, g.t, 1.0) for g in batch["gt"][0] if g.obj_id in est.obj_ids]
    left = draw_overlay(rgb, K, gt, est.model_points)
    right = draw_overlay(rgb, K, poses, est.model_points)
    sep = np.full((rgb.shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([left, sep, right], axis=1)


class _Frames(torch.utils.data.Dataset):
    """The first ``n`` samples of a PoseDataset; a frame that cannot be used gives a
    ``(where, error)`` pair instead (its reason travels to the main process with workers too)."""

    def __init__(self, data, n: int) -> None:
        self.data, self.n = data, int(n)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        try:
            return self.data.load(i)
        except So3poseError as e:
            return (self.data.describe(i), e)


def _collate(items: list) -> dict[str, Any]:
    """``dataset.collate`` of the samples, with ``skipped``: the ``(where, error)`` pairs."""
    from so3pose.data.dataset import collate

    skipped = [x for x in items if isinstance(x, tuple)]
    batch = collate([None if isinstance(x, tuple) else x for x in items])
    batch["skipped"] = skipped
    return batch


def _skip_reason(where: str, error: Exception) -> tuple[str, str]:
    """``(kind, first)`` of a skipped frame: the reason without the file it names, and that
    file (else ``where``, the frame, with the whole message)."""
    from so3pose.data.sampling import TooFewPoints

    msg = str(error)
    if isinstance(error, TooFewPoints):
        return "too few valid depth points", f"{where}: {msg}"
    head, sep, rest = msg.partition(": ")
    if sep and ("/" in head or "\\" in head):
        return rest, head
    return msg, where


class _Skips:
    """Skipped frames counted by kind of reason, the first frame of each kept."""

    def __init__(self) -> None:
        self.n = 0
        self.kinds: dict[str, list] = {}  # kind -> [count, first]

    def add(self, skipped: list[tuple[str, Exception]]) -> None:
        for where, error in skipped:
            self.n += 1
            kind, first = _skip_reason(where, error)
            self.kinds.setdefault(kind, [0, first])[0] += 1

    def lines(self) -> list[str]:
        """One line per kind, e.g. ``12 frames skipped: mask file not found (first: <path>)``."""
        return [f"{c} frame{'s' if c != 1 else ''} skipped: {kind} (first: {first})"
                for kind, (c, first) in self.kinds.items()]  # fmt: skip


@dataclasses.dataclass
class _ModeOutput:
    """Estimates and timings of one evaluation mode (refinement) during the pass."""

    out: Path
    icp: bool
    search: bool
    csv: Path
    estimates: list = dataclasses.field(default_factory=list)
    times: list = dataclasses.field(default_factory=list)


def evaluate(cfg: EvalConfig) -> dict[str, Any]:
    """Run the evaluation; returns the score report."""
    mode = {"icp": cfg.icp, "search": cfg.search}
    return evaluate_modes(cfg, {"": mode})[""]


@dataclasses.dataclass
class _Pass:
    """What each frame of an evaluation pass needs (built once per process)."""

    est: Any
    frames: "_Frames"
    modes: list["_ModeOutput"]
    oracle: bool
    n_overlays: int


@dataclasses.dataclass
class _FrameResult:
    """One frame's outcome: its skip reasons, ids, and per mode ``(poses, seconds)``."""

    skipped: list
    scene_id: int = -1
    im_id: int = -1
    per_mode: list = dataclasses.field(default_factory=list)


def _build_pass(cfg: EvalConfig, outs: dict[str, "_ModeOutput"], with_depth: bool) -> _Pass:
    """The estimator and the frames of ``cfg`` (one-line errors for a bad run or dataset)."""
    from so3pose.data.bop_images import BopSplit
    from so3pose.data.dataset import PoseDataset
    from so3pose.runtime_onnx import load_estimator

    # Only the oracle (ground-truth labels) needs the visible masks; the network reads none.
    split = BopSplit(Path(cfg.dataset), cfg.split, targets_path=_targets_path(cfg),
                     load_masks=cfg.oracle)  # fmt: skip
    missing = split.missing_mask_dir() if cfg.oracle else None
    if missing is not None:
        raise So3poseError(f"--oracle needs the visible masks: folder not found: {missing}")
    est = load_estimator(cfg.run, cfg.device, cfg.backend, cfg.onnx, n_points=cfg.points,
                         drop_plane=cfg.drop_plane, stage2=cfg.stage2,
                         max_depth=cfg.max_depth, stage2_draws=cfg.stage2_draws,
                         compile=cfg.compile)  # fmt: skip
    data = PoseDataset(
        [split],
        est.obj_ids,
        est.keypoints_dict,
        est.n_points,
        augment=False,
        seed=est.seed,
        image_scale=est.image_scale,
        depth_fill=est.depth_fill,
        drop_plane=est.drop_plane,
        max_depth=est.max_depth,
        with_depth=with_depth or est.stage2 is not None,
        targets=cfg.oracle,
        grey=cfg.grey,
    )
    n_frames = len(data) if cfg.max_frames is None else min(len(data), cfg.max_frames)
    return _Pass(est, _Frames(data, n_frames), list(outs.values()), cfg.oracle, cfg.n_overlays)


def _evaluate_frame(p: _Pass, index: int, batch: dict[str, Any]) -> _FrameResult:
    """Network once, then each mode's poses; the first mode's overlay for the first frames.

    Time per mode: the network's time plus that mode's voting, fitting and refinement.
    """
    result = _FrameResult(batch.pop("skipped"))
    if batch["batch_size"] == 0:
        return result
    est = p.est
    cuda = est.device.type == "cuda"

    def clock() -> float:
        if cuda:
            torch.cuda.synchronize()
        return time.perf_counter()

    batch = {k: v.to(est.device) if torch.is_tensor(v) else v for k, v in batch.items()}
    t0 = clock()
    outputs = None if p.oracle else est.network_outputs(batch)
    t_net = clock() - t0
    result.scene_id, result.im_id = int(batch["scene_id"][0]), int(batch["im_id"][0])
    for k, m in enumerate(p.modes):
        t1 = clock()
        poses = est.poses_for_batch(
            batch, icp=m.icp, oracle=p.oracle, search=m.search, outputs=outputs
        )[0]
        result.per_mode.append((poses, t_net + clock() - t1))
        if k == 0 and index < p.n_overlays:
            from so3pose.viz import save_image

            name = f"{result.scene_id:06d}_{result.im_id:06d}.png"
            save_image(m.out / "overlays" / name, _overlay(batch, poses, est))
    return result


_WORKER_PASS: _Pass | None = None
"""The pass of a ``--jobs`` worker process (set by :func:`_init_worker`)."""


def _init_worker(cfg: EvalConfig, outs: dict[str, "_ModeOutput"], with_depth: bool,
                 threads: int) -> None:  # fmt: skip
    global _WORKER_PASS
    torch.set_num_threads(threads)
    _WORKER_PASS = _build_pass(cfg, outs, with_depth)


def _worker_frame(index: int) -> _FrameResult:
    assert _WORKER_PASS is not None
    with one_blas_thread():  # as Estimator.predict: numpy's spinning BLAS would slow torch
        return _evaluate_frame(_WORKER_PASS, index, _collate([_WORKER_PASS.frames[index]]))


def _frame_results(cfg: EvalConfig, p: _Pass, outs, with_depth: bool):
    """The frames' results in order: in this process, or over ``cfg.jobs`` worker processes
    (spawned, sharing this process's torch threads, at least one each; frames are independent,
    so the results are the same)."""
    n = len(p.frames)
    if cfg.jobs <= 1 or n <= 1:
        loader = DataLoader(p.frames, batch_size=1, shuffle=False, num_workers=cfg.workers,
                            collate_fn=_collate)  # fmt: skip
        with one_blas_thread():  # the frames' sampling (in the loader) and the network
            for i, batch in enumerate(loader):
                yield _evaluate_frame(p, i, batch)
        return
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    jobs = min(cfg.jobs, n)
    args = (cfg, outs, with_depth, max(1, torch.get_num_threads() // jobs))
    with ctx.Pool(jobs, initializer=_init_worker, initargs=args) as pool:
        yield from pool.imap(_worker_frame, range(n))
        _close(pool)


def _score_modes(cfg: EvalConfig, targets: Path | None, sym, outs: list[_ModeOutput]) -> list:
    """``scoring.score_estimates_with_errors`` of each mode's estimates: in this process, or
    with ``cfg.jobs > 1`` over as many spawned processes as there are modes (at most ``jobs``;
    the scores do not depend on where they are computed)."""
    from so3pose import scoring

    args = [(Path(cfg.dataset), cfg.split, m.estimates, targets, sym) for m in outs]
    if cfg.jobs <= 1 or len(args) <= 1:
        return [scoring.score_estimates_with_errors(*a) for a in args]
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(min(cfg.jobs, len(args))) as pool:
        scores = pool.starmap(scoring.score_estimates_with_errors, args)
        _close(pool)
    return scores


def _close(pool: Any) -> None:
    """Let a pool's workers finish and exit on their own (leaving its ``with`` block would kill
    them, and the resource tracker then warns at exit of semaphores they had not released)."""
    pool.close()
    pool.join()


def evaluate_modes(cfg: EvalConfig, modes: dict[str, dict[str, bool]]) -> dict[str, dict]:
    """Evaluate several refinements in one pass over the split (the network runs once a frame).

    Args:
        cfg: the evaluation settings; its ``icp`` / ``search`` flags are replaced per mode.
        modes: name -> ``{"icp": bool, "search": bool}``; each mode writes the outputs listed
            in the module docstring into ``cfg.out / name`` (``""``: into ``cfg.out``) and
            prints its table. Overlays are drawn for the first mode only.

    Returns:
        name -> score report. A mode's time per image is the network's time plus its own
        voting, fitting and refinement. ``cfg.jobs`` processes share the frames.
    """
    from tqdm import tqdm

    from so3pose import scoring
    from so3pose.data import bop
    from so3pose.viz import plot_accuracy_curves

    if not modes:
        raise So3poseError("evaluate_modes: no mode given")
    if cfg.jobs < 1:
        raise So3poseError("--jobs must be a positive integer")
    dataset = Path(cfg.dataset)
    if not dataset.is_dir():
        raise So3poseError(f"--dataset: folder not found: {dataset}")
    targets = _targets_path(cfg)
    csv_name = f"so3pose_{dataset.resolve().name}-{cfg.split}.csv"
    outs: dict[str, _ModeOutput] = {}
    for name, flags in modes.items():
        out = Path(cfg.out) / name if name else Path(cfg.out)
        icp, search = bool(flags.get("icp", False)), bool(flags.get("search", False))
        outs[name] = _ModeOutput(out, icp, search, out / csv_name)
    with_depth = any(m.search for m in outs.values())
    p = _build_pass(cfg, outs, with_depth)  # before any output: bad input leaves none
    for m in outs.values():
        m.out.mkdir(parents=True, exist_ok=True)
        mode_cfg = dataclasses.replace(cfg, out=str(m.out), icp=m.icp, search=m.search)
        write_json_atomic(
            m.out / "eval_config.json", dataclasses.asdict(mode_cfg) | {"targets": str(targets)}
        )
    skips = _Skips()
    results = _frame_results(cfg, p, outs, with_depth)
    for i, r in enumerate(tqdm(results, total=len(p.frames), desc="evaluate", unit="img")):
        skips.add(r.skipped)
        for m, (poses, dt) in zip(outs.values(), r.per_mode, strict=False):  # none: skipped
            m.times.append(dt)
            for obj_id, R, t, score in poses:
                m.estimates.append(
                    bop.PoseEstimate(r.scene_id, r.im_id, int(obj_id), float(score), R, t, dt)
                )
        if (i + 1) % FLUSH_EVERY == 0:
            for m in outs.values():
                bop.write_results_csv(m.csv, m.estimates)
    sym = scoring.symmetric_ids_of(dataset, cfg.symmetric_ids)
    for m in outs.values():
        bop.write_results_csv(m.csv, m.estimates)
    scored = _score_modes(cfg, targets, sym, list(outs.values()))
    reports = {}
    for (name, m), (report, errors) in zip(outs.items(), scored, strict=True):
        write_json_atomic(m.out / "report.json", dict(report))
        table = scoring.format_table(report, sym)
        (m.out / "table.txt").write_text(table + "\n")
        title = f"{dataset.name}/{cfg.split}" + (" (oracle)" if cfg.oracle else "")
        if name:
            title += f" ({name})"
        curves = {k: errors[k] for k in ("ADD-S", "ADD(-S)")}
        plot_accuracy_curves(curves, m.out / "accuracy.png", title=title)
        print(table)
        mean_ms = 1000.0 * float(np.mean(m.times)) if m.times else float("nan")
        print(
            f"{len(m.times)} images ({skips.n} skipped), {len(m.estimates)} estimates, "
            f"{mean_ms:.1f} ms/image; results in {m.out}"
        )
        reports[name] = report
    for line in skips.lines():  # once per kind of reason, for all modes
        print(line)
    return reports
