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


def evaluate_modes(cfg: EvalConfig, modes: dict[str, dict[str, bool]]) -> dict[str, dict]:
    """Evaluate several refinements in one pass over the split (the network runs once a frame).

    Args:
        cfg: the evaluation settings; its ``icp`` / ``search`` flags are replaced per mode.
        modes: name -> ``{"icp": bool, "search": bool}``; each mode writes the outputs listed
            in the module docstring into ``cfg.out / name`` (``""``: into ``cfg.out``) and
            prints its table. Overlays are drawn for the first mode only.

    Returns:
        name -> score report. A mode's time per image is the network's time plus its own
        voting, fitting and refinement.
    """
    from tqdm import tqdm

    from so3pose import scoring
    from so3pose.data import bop
    from so3pose.data.bop_images import BopSplit
    from so3pose.data.dataset import PoseDataset
    from so3pose.viz import plot_accuracy_curves, save_image

    if not modes:
        raise So3poseError("evaluate_modes: no mode given")
    dataset = Path(cfg.dataset)
    if not dataset.is_dir():
        raise So3poseError(f"--dataset: folder not found: {dataset}")
    targets = _targets_path(cfg)
    # Only the oracle (ground-truth labels) needs the visible masks; the network reads none.
    split = BopSplit(dataset, cfg.split, targets_path=targets, load_masks=cfg.oracle)
    missing = split.missing_mask_dir() if cfg.oracle else None
    if missing is not None:
        raise So3poseError(f"--oracle needs the visible masks: folder not found: {missing}")
    from so3pose.runtime_onnx import load_estimator

    est = load_estimator(cfg.run, cfg.device, cfg.backend, cfg.onnx, n_points=cfg.points,
                         drop_plane=cfg.drop_plane, stage2=cfg.stage2)  # fmt: skip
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
        with_depth=any(m.get("search", False) for m in modes.values()) or est.stage2 is not None,
        targets=cfg.oracle,
    )
    n_frames = len(data) if cfg.max_frames is None else min(len(data), cfg.max_frames)
    loader = DataLoader(_Frames(data, n_frames), batch_size=1, shuffle=False,
                        num_workers=cfg.workers, collate_fn=_collate)  # fmt: skip
    csv_name = f"so3pose_{dataset.resolve().name}-{cfg.split}.csv"
    outs: dict[str, _ModeOutput] = {}
    for name, flags in modes.items():
        out = Path(cfg.out) / name if name else Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        icp, search = bool(flags.get("icp", False)), bool(flags.get("search", False))
        mode_cfg = dataclasses.replace(cfg, out=str(out), icp=icp, search=search)
        write_json_atomic(
            out / "eval_config.json", dataclasses.asdict(mode_cfg) | {"targets": str(targets)}
        )
        outs[name] = _ModeOutput(out, icp, search, out / csv_name)
    first = next(iter(outs.values()))
    skips = _Skips()
    cuda = est.device.type == "cuda"

    def clock() -> float:
        if cuda:
            torch.cuda.synchronize()
        return time.perf_counter()

    for i, batch in enumerate(tqdm(loader, total=n_frames, desc="evaluate", unit="img")):
        skips.add(batch.pop("skipped"))
        if batch["batch_size"] == 0:
            continue
        batch = {k: v.to(est.device) if torch.is_tensor(v) else v for k, v in batch.items()}
        t0 = clock()
        outputs = None if cfg.oracle else est.network_outputs(batch)
        t_net = clock() - t0
        sid, iid = int(batch["scene_id"][0]), int(batch["im_id"][0])
        for m in outs.values():
            t1 = clock()
            poses = est.poses_for_batch(
                batch, icp=m.icp, oracle=cfg.oracle, search=m.search, outputs=outputs
            )[0]
            dt = t_net + clock() - t1
            m.times.append(dt)
            for obj_id, R, t, score in poses:
                m.estimates.append(bop.PoseEstimate(sid, iid, int(obj_id), float(score), R, t, dt))
            if m is first and i < cfg.n_overlays:
                save_image(m.out / "overlays" / f"{sid:06d}_{iid:06d}.png",
                           _overlay(batch, poses, est))  # fmt: skip
            if (i + 1) % FLUSH_EVERY == 0:
                bop.write_results_csv(m.csv, m.estimates)
    sym = scoring.symmetric_ids_of(dataset, cfg.symmetric_ids)
    reports = {}
    for name, m in outs.items():
        bop.write_results_csv(m.csv, m.estimates)
        report, errors = scoring.score_estimates_with_errors(
            dataset, cfg.split, m.estimates, targets, sym
        )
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
