"""The training loop of the stage-2 crop network (``so3pose train --stage 2``).

Data: object-centred crops (:mod:`so3pose.data.crop_cache`) of the ground-truth instances of
the training splits, ``crops_per_instance`` per instance, with the visible masks eroded or
dilated by up to ``seg_noise`` pixels (stage 1's segmentation errors); held-out crops of
``val_split`` with the true visible masks. One network for all objects, conditioned on the class
(:mod:`so3pose.models.crop_nets`).

Training: L1 loss of the K + 1 keypoint offsets (metres, summed over xyz, mean over the points
of the true mask and the offsets), Adam at a constant learning rate, ``batch_size`` crops of
``n_points`` points (a fresh random draw of the stored points) per step, a colour gain jitter
per crop. The budget is the **process CPU time of the training steps**
(``time.process_time()``: all threads, evaluations and cache building excluded); every
``eval_every`` CPU minutes (and at the end) the held-out crops are scored, a row is appended to
the curve, and the state and the stage-2 file are written (atomically). ``resume`` goes on from
the state: the same crops, weights, Adam moments and random stream.

Held-out score: per crop, the main mode of each keypoint's votes ``point - offset``
(:func:`so3pose.voting.mean_shift`) plus the crop centre, ``fit_rigid`` of the model keypoints
to them; ADD(-S) on the model vertices against 0.1 x the diameter. Instances with fewer than 30
segmented points have no crop and count as failures.

State folder (``RUN/stage2/`` for ``so3pose train``, ``RUN/stage2-<part>/`` with ``--part``)::

    config.json     the resolved CropTrainConfig and the object ids
    keypoints.json  keypoint cache (so3pose.keypoints)
    crops/<i>_<dataset name>/crops_*.npz   crop caches of dataset i (reused by --resume)
    checkpoint.pt   the training state at the last evaluation
    curve.csv       one row per evaluation: CPU minutes, steps, loss, held-out % per object

and ``RUN/stage2.pt``, the stage-2 file that :class:`so3pose.Estimator` attaches: the network
as its part ``main`` (``--part``: that name), the file's other parts kept.
"""

import csv
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from so3pose.blas import torch_threads
from so3pose.config import CropTrainConfig
from so3pose.data.crop_cache import CropSet, build_crop_cache, cache_name, offset_targets
from so3pose.engine.logging_utils import write_json_atomic
from so3pose.errors import So3poseError

__all__ = [
    "CropObjects",
    "CropTrainer",
    "crop_poses",
    "load_crop_objects",
    "score_crops",
    "train_crops",
]

STATE_KIND = "so3pose-stage2-training"
FIELDS = ("candidate", "cpu_min", "steps", "wall_min", "train_loss", "eval_set", "n")
"""The first columns of a curve; one column per object (``obj<id>``, %) and ``mean`` follow."""
TRAIN_SEED, HELDOUT_SEED = 0, 1
"""Seeds of the crop draws of the training caches and of the held-out cache."""
DROP_STREAM = 7_919
"""Offset of the ``rgb_dropout`` generator's seed from ``seed``."""
GREY = 128 / 255
"""The flat grey of a dropped crop's colours (stage 1 drops to the same 128 of 255)."""


@dataclass
class CropObjects:
    """The objects a crop network learns.

    Attributes:
        ids: sorted BOP object ids (class ``i`` is ``ids[i]``).
        keypoints: obj_id -> (K + 1, 3) keypoints, centre last, object frame, metres.
        vertices: obj_id -> (V, 3) model vertices, metres (ADD(-S)).
        infos: obj_id -> :class:`so3pose.data.bop.ModelInfo` (diameter, symmetries).
    """

    ids: list[int]
    keypoints: dict[int, np.ndarray]
    vertices: dict[int, np.ndarray]
    infos: dict[int, Any]


def drop_colours(rgb: Tensor, p: float, g: torch.Generator) -> Tensor:
    """``rgb (B, N, 3)`` with each crop's colours, with probability ``p``, flat :data:`GREY`;
    one draw per crop from ``g``."""
    drop = torch.rand(rgb.shape[0], generator=g) < p
    return torch.where(drop[:, None, None], torch.full_like(rgb, GREY), rgb)


def load_crop_objects(cfg: CropTrainConfig, keypoint_cache: Path | None = None) -> CropObjects:
    """The objects of ``cfg.data`` / ``cfg.obj_ids``: keypoints (FPS, seed 0), vertices, infos.

    Raises:
        So3poseError: a missing dataset folder, models_info or model file, an unknown id.
    """
    from so3pose.engine.run_folder import resolve_objects

    ids, infos, models_dir = resolve_objects(cfg)
    return crop_objects(ids, infos, models_dir, cfg.n_keypoints, keypoint_cache)


def crop_objects(
    ids: Sequence[int],
    infos: Mapping[int, Any],
    models_dir: Mapping[int, Path],
    n_keypoints: int,
    keypoint_cache: Path | None = None,
) -> CropObjects:
    """:class:`CropObjects` of resolved objects (``so3pose.engine.run_folder.resolve_objects``):
    ``n_keypoints`` FPS keypoints + centre (cached in ``keypoint_cache``) and the vertices."""
    from so3pose.data import bop
    from so3pose.keypoints import keypoints_with_centre, load_or_compute_keypoints

    kp, verts = {}, {}
    for o in ids:
        kps = load_or_compute_keypoints(models_dir[o], [o], n_keypoints, keypoint_cache)
        kp[o] = keypoints_with_centre(kps[o])
        verts[o] = bop.load_model(models_dir[o], o).vertices
    return CropObjects(sorted(int(o) for o in ids), kp, verts, dict(infos))


def crop_poses(
    net: nn.Module, crops: CropSet, objects: CropObjects, m: int
) -> list[tuple[int, float, np.ndarray]]:
    """Per crop of ``crops``, in order: its object id, the ADD(-S) error (metres) and the rotation
    ``(3, 3)`` of the pose from its votes (module docstring, "Held-out score").

    Args:
        net: crop network (put in eval mode here, its mode restored after).
        crops: the crops; m: points per crop (the first ``m`` stored ones).
        objects: the objects (keypoints, vertices, diameters, symmetries).
    """
    from so3pose.geometry.fitting import fit_rigid
    from so3pose.metrics import add_s
    from so3pose.voting import mean_shift

    training = net.training
    net.eval()
    poses = []
    with torch.no_grad():
        for s in range(0, len(crops), 64):
            ix = torch.arange(s, min(s + 64, len(crops)))
            p, n, rgb, _, cls, _ = crops.batch(ix, m, None, False)
            votes = p[:, None] - net(p, n, rgb, cls)  # (B, K1, N, 3)
            B, K1 = votes.shape[:2]
            found, _ = mean_shift(votes.reshape(B * K1, m, 3).double())
            modes = found.reshape(B, K1, 3).numpy()
            for b, i in enumerate(ix.tolist()):
                o, info = int(crops.obj_id[i]), objects.infos[int(crops.obj_id[i])]
                R, t = fit_rigid(objects.keypoints[o], modes[b] + crops.centre[i])
                err = add_s(R, t, crops.R[i], crops.t[i], objects.vertices[o], info.is_symmetric)
                poses.append((o, float(err), R))
    net.train(training)
    return poses


def score_crops(net: nn.Module, crops: CropSet, objects: CropObjects, m: int) -> dict[str, Any]:
    """Held-out ADD(-S)-0.1d in % per object (``obj<id>``; "" without held-out instances), the
    ``mean`` over the objects that have some, and ``n`` instances.

    Args:
        net: crop network (:func:`crop_poses`).
        crops: held-out crops; their ``missing`` instances count as failures.
        objects: the objects (keypoints, vertices, diameters, symmetries).
        m: points per crop (the first ``m`` stored ones).
    """
    ok = [(o, err < 0.1 * objects.infos[o].diameter)
          for o, err, _ in crop_poses(net, crops, objects, m)]  # fmt: skip
    row: dict[str, Any] = {}
    for o in objects.ids:
        hits = [h for oo, h in ok if oo == o]
        n_o = len(hits) + int((crops.missing == o).sum())
        row[f"obj{o}"] = 100.0 * sum(hits) / n_o if n_o else ""
    scores = [v for k, v in row.items() if v != ""]
    row["mean"] = float(np.mean(scores)) if scores else 0.0
    row["n"] = len(ok) + len(crops.missing)
    return row


def _heldout_split(cfg: CropTrainConfig) -> str | None:
    first = Path(cfg.data[0])
    if cfg.val_split is None:
        return "test" if (first / "test").is_dir() else None
    if not (first / cfg.val_split).is_dir():
        raise So3poseError(f"--val-split {cfg.val_split}: no folder {first / cfg.val_split}")
    return cfg.val_split


def _check_fits(state: Mapping[str, Any], path: Path, cfg: CropTrainConfig, ids) -> None:
    """A state to resume has ``cfg``'s candidate, objects and keypoint count (else an error)."""
    if state.get("candidate") != cfg.candidate:
        raise So3poseError(f"--resume: {path} trains a {state.get('candidate')!r} network, "
                           f"not --candidate {cfg.candidate}")  # fmt: skip
    saved = state.get("obj_ids")  # states of the benchmark harness before it came here: none
    if saved is not None and [int(o) for o in saved] != [int(o) for o in ids]:
        raise So3poseError(f"--resume: {path} was trained for objects {list(saved)}, "
                           f"--data / --obj-ids give {list(ids)}")  # fmt: skip
    n_out = state.get("n_out", cfg.n_keypoints + 1)
    if n_out != cfg.n_keypoints + 1:
        raise So3poseError(f"--resume: {path} votes for {n_out - 1} keypoints, not "
                           f"--n-keypoints {cfg.n_keypoints}")  # fmt: skip


class CropTrainer:
    """State of one crop-network training; :meth:`run` trains until the budget is spent.

    Args:
        cfg: the configuration.
        state_dir: folder of ``config.json``, ``checkpoint.pt``, ``curve.csv`` (module docs).
        resume: go on from ``state_dir/checkpoint.pt`` (it must exist and fit ``cfg``).
        cache_dirs: folder of the crop caches of each dataset of ``cfg.data`` (default:
            ``state_dir/crops/<i>_<dataset name>``).
        stage1_run: a run folder whose stage 1 (``config.json``), if any, must not know objects
            that this training leaves out.

    Raises:
        So3poseError: bad datasets, no training crops, a state missing or for other objects.
    """

    def __init__(
        self,
        cfg: CropTrainConfig,
        state_dir: str | Path,
        resume: bool = False,
        cache_dirs: Sequence[str | Path] | None = None,
        stage1_run: str | Path | None = None,
    ) -> None:
        from so3pose.engine.run_folder import resolve_objects, train_splits

        self.cfg, self.state_dir = cfg, Path(state_dir)
        self.state_path = self.state_dir / "checkpoint.pt"
        """The training state (weights, Adam, random stream, step, CPU and wall time)."""
        self.curve_path = self.state_dir / "curve.csv"
        """One row per evaluation and held-out set (``FIELDS``, then % per object, mean)."""
        state = self._check_state(resume)
        ids, infos, models_dir = resolve_objects(cfg)  # every check before anything is written
        if stage1_run is not None:
            _check_stage1_objects(Path(stage1_run), ids)
        splits = [(i, d, s) for i, d in enumerate(cfg.data)
                  for s in train_splits(Path(d), cfg.train_splits)]  # fmt: skip
        heldout_split = _heldout_split(cfg)
        if state is not None:
            _check_fits(state, self.state_path, cfg, ids)
        self.objects = crop_objects(ids, infos, models_dir, cfg.n_keypoints,
                                    self.state_dir / "keypoints.json")  # fmt: skip
        self._load_crops(splits, heldout_split, cache_dirs)
        self._build(state)
        write_json_atomic(self.state_dir / "config.json", {
            "format": "so3pose-stage2", "config": cfg.to_dict(), "obj_ids": self.objects.ids,
            "training_crops": len(self.train_set), "heldout_split": heldout_split,
        })  # fmt: skip

    def _load_crops(self, splits, heldout_split: str | None, cache_dirs) -> None:
        """``train_set`` of the ``(dataset index, dataset, split)`` triples, ``heldout``."""
        cfg = self.cfg
        dirs = [Path(d) for d in cache_dirs] if cache_dirs else [
            self.state_dir / "crops" / f"{i}_{Path(d).name}" for i, d in enumerate(cfg.data)
        ]  # fmt: skip
        per, seg = cfg.crops_per_instance, cfg.seg_noise
        sets = [self.cache(d, s, dirs[i], per, seg, TRAIN_SEED) for i, d, s in splits]
        self.train_set = CropSet.concat(sets)
        if len(self.train_set) == 0:
            raise So3poseError(f"--data {' '.join(cfg.data)}: no training crops of objects "
                               f"{self.objects.ids}")  # fmt: skip
        self.heldout = None if heldout_split is None else self.cache(
            cfg.data[0], heldout_split, dirs[0], 1, 0, HELDOUT_SEED)  # fmt: skip

    def _build(self, state: Mapping[str, Any] | None) -> None:
        """Network (seeded), Adam and the batch generator; restored from ``state`` if given."""
        from so3pose.models.crop_nets import make_crop_net

        cfg = self.cfg
        torch.manual_seed(cfg.seed)
        self.net = make_crop_net(cfg.candidate, len(self.objects.ids), cfg.n_keypoints + 1)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.drop_gen = torch.Generator().manual_seed(cfg.seed + DROP_STREAM)
        """Draws of ``rgb_dropout`` alone, so that ``rgb_dropout=0`` changes no other draw."""
        self.step, self.cpu_used, self.wall_used = 0, 0.0, 0.0
        self.losses: list[float] = []
        if state is not None:
            _load_weights(self.net, state, self.state_path)
            self.opt.load_state_dict(state["opt"])
            self.gen.set_state(state["gen"])
            if "drop_gen" in state:  # states written before rgb_dropout lack it
                self.drop_gen.set_state(state["drop_gen"])
            self.step, self.cpu_used = int(state["step"]), float(state["cpu_used"])
            self.wall_used = float(state["wall_used"])
            print(f"resumed at step {self.step}, {self.cpu_used / 60:.1f} CPU-min", flush=True)
        elif self.curve_path.exists():
            self.curve_path.unlink()

    def _check_state(self, resume: bool) -> dict[str, Any] | None:
        """The saved state for ``resume`` (None for a fresh start); errors before any work."""
        if self.state_dir.exists() and not self.state_dir.is_dir():
            raise So3poseError(f"{self.state_dir}: exists and is not a folder")
        if not resume:
            if self.state_path.exists():
                raise So3poseError(f"{self.state_path} exists: a stage-2 training is there "
                                   "(use --resume, or another --out)")  # fmt: skip
            return None
        if not self.state_path.is_file():
            raise So3poseError(f"--resume: no stage-2 state {self.state_path} to resume")
        return _load_state(self.state_path)

    def cache(self, data, split: str, folder: Path, per: int, seg: int, seed: int) -> CropSet:
        """The crops of ``data/split`` (cut and written to ``folder`` the first time)."""
        name = cache_name(split, per, seg, self.cfg.store)
        path = build_crop_cache(data, split, self.objects.keypoints, folder / name, per, seg,
                                self.cfg.store, seed)  # fmt: skip
        return CropSet.load(path, self.objects.ids)

    def finished(self) -> bool:
        """Whether the budget (``minutes`` of CPU time, or ``steps``) is spent."""
        if self.cfg.steps is not None:
            return self.step >= self.cfg.steps
        return self.cpu_used >= 60.0 * float(self.cfg.minutes or 0.0)

    def train_step(self) -> float:
        """One Adam step on a random batch; the step's CPU and wall time are added up."""
        c0, w0 = time.process_time(), time.time()
        ix = torch.randint(0, len(self.train_set), (self.cfg.batch_size,), generator=self.gen)
        p, n, rgb, fg, cls, kpt = self.train_set.batch(ix, self.cfg.n_points, self.gen, True)
        if self.cfg.rgb_dropout > 0:
            rgb = drop_colours(rgb, self.cfg.rgb_dropout, self.drop_gen)
        err = (self.net(p, n, rgb, cls) - offset_targets(p, kpt)).abs().sum(-1)  # (B, K1, N)
        w = fg[:, None]
        loss = (err * w).sum() / (w.sum() * err.shape[1]).clamp(min=1)
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        self.losses.append(loss.item())
        self.step += 1
        self.cpu_used += time.process_time() - c0
        self.wall_used += time.time() - w0
        return self.losses[-1]

    def evaluate(self, sets: Mapping[str, CropSet]) -> list[dict[str, Any]]:
        """One curve row per named held-out set (:func:`score_crops` + step, times, loss)."""
        rows = []
        loss = round(float(np.mean(self.losses[-200:])), 5) if self.losses else ""
        for name, crops in sets.items():
            row = score_crops(self.net, crops, self.objects, self.cfg.n_points)
            row.update(candidate=self.cfg.candidate, cpu_min=round(self.cpu_used / 60, 2),
                       steps=self.step, wall_min=round(self.wall_used / 60, 2), eval_set=name,
                       train_loss=loss)  # fmt: skip
            rows.append(row)
        return rows

    def append_rows(self, path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
        """Append curve rows to a CSV (header first when the file is new)."""
        keys = [*FIELDS, *(f"obj{o}" for o in self.objects.ids), "mean"]
        new = not path.exists()
        with path.open("a", newline="") as fh:
            w = csv.DictWriter(fh, keys, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerows(rows)

    def progress_line(self, rows: Sequence[Mapping[str, Any]]) -> str:
        """One line: step, CPU and wall minutes, loss, the held-out mean of each set."""
        loss = f"{np.mean(self.losses[-200:]):.5f}" if self.losses else "-"
        held = "".join(f"; {r['eval_set']} held-out ADD(-S)-0.1d {r['mean']:.1f} % (n {r['n']})"
                       for r in rows)  # fmt: skip
        return (f"stage 2 {self.cfg.candidate}: step {self.step}, {self.cpu_used / 60:.2f} "
                f"CPU-min ({self.wall_used / 60:.2f} min wall), loss {loss}{held}")  # fmt: skip

    def save_state(self) -> None:
        """``checkpoint.pt``, atomically (loads with ``weights_only=True``)."""
        from so3pose.engine.checkpoint import atomic_torch_save

        doc = dict(
            kind=STATE_KIND, candidate=self.cfg.candidate, net=self.net.state_dict(),
            opt=self.opt.state_dict(), gen=self.gen.get_state(),
            drop_gen=self.drop_gen.get_state(), step=self.step,
            cpu_used=self.cpu_used, wall_used=self.wall_used, obj_ids=self.objects.ids,
            n_out=len(self.objects.keypoints[self.objects.ids[0]]),
            keypoints={str(o): torch.as_tensor(k) for o, k in self.objects.keypoints.items()},
            n_points=self.cfg.n_points,
        )  # fmt: skip
        atomic_torch_save(doc, self.state_path)

    def write_stage(self, path: str | Path) -> None:
        """The network as part ``cfg.part_name`` of the stage-2 file ``path``, its other parts
        kept (:func:`so3pose.stage2.save_stage_part`, atomic)."""
        from so3pose.stage2 import CropStage, save_stage_part

        was_training = self.net.training
        stage = CropStage(self.net, self.objects.ids, self.objects.keypoints, self.cfg.n_points,
                          self.cfg.candidate, name=self.cfg.part_name)  # fmt: skip
        save_stage_part(path, stage)
        self.net.train(was_training)  # CropStage put it in eval mode

    def checkpoint(self, stage_file: Path | None) -> None:
        """Score the held-out subset, append the curve, print, save the state (+ stage file)."""
        sets = {} if self.heldout is None else {"clean": self.heldout.subset(self.cfg.eval_stride)}
        rows = self.evaluate(sets)
        if rows:
            self.append_rows(self.curve_path, rows)
        print(self.progress_line(rows), flush=True)
        self.save_state()
        if stage_file is not None:
            self.write_stage(stage_file)

    def run(self, stage_file: str | Path | None = None) -> None:
        """Train until :meth:`finished`; a checkpoint at the start, every ``eval_every`` CPU
        minutes and at the end (``stage_file``: also write the stage-2 file each time)."""
        stage = None if stage_file is None else Path(stage_file)
        every = 60.0 * self.cfg.eval_every
        print(f"stage 2 {self.cfg.candidate}: {sum(p.numel() for p in self.net.parameters())} "
              f"parameters, {len(self.train_set)} training crops, held-out "
              f"{len(self.heldout) if self.heldout is not None else 0}", flush=True)  # fmt: skip
        if self.step and self.finished():
            print(f"stage 2: the budget is spent at step {self.step} (give more --minutes or "
                  "--steps to go on)", flush=True)  # fmt: skip
            if stage is not None:
                self.write_stage(stage)
            return
        next_eval = (math.floor(self.cpu_used / every) + 1) * every if self.step else 0.0
        while True:
            done = self.finished()
            if self.cpu_used >= next_eval or done:
                self.checkpoint(stage)
                next_eval += every
                if done:
                    break
            self.train_step()


def stage_from_state(
    path: str | Path, objects: CropObjects | None = None, n_points: int | None = None
):
    """The :class:`so3pose.stage2.CropStage` of a training state (``checkpoint.pt``).

    Args:
        path: the state file.
        objects: the objects it was trained on; needed only for states without them (written
            by the benchmark harness before the training moved into the package).
        n_points: points per crop (default: the state's, else 128).

    Raises:
        So3poseError: a missing or unreadable state, no objects, weights that do not fit.
    """
    from so3pose.models.crop_nets import make_crop_net
    from so3pose.stage2 import CropStage

    path = Path(path)
    state = _load_state(path)
    if "keypoints" in state:
        ids = [int(o) for o in state["obj_ids"]]
        kp = {int(o): k.double().numpy() for o, k in state["keypoints"].items()}
    elif objects is not None:
        ids, kp = objects.ids, objects.keypoints
    else:
        raise So3poseError(f"{path} does not name its objects: give the dataset it was trained on")
    net = make_crop_net(state["candidate"], len(ids), len(kp[ids[0]]))
    _load_weights(net, state, path)
    m = int(n_points or state.get("n_points", 128))
    return CropStage(net, ids, kp, m, state["candidate"])


def _load_state(path: Path) -> dict[str, Any]:
    """A training state (``checkpoint.pt``), checked to be one (So3poseError otherwise)."""
    from so3pose.engine.checkpoint import read_torch_file

    state = read_torch_file(path, "stage-2 training state")
    if not isinstance(state, dict) or not {"net", "step", "candidate"} <= set(state):
        raise So3poseError(f"{path}: not a stage-2 training state")
    return state


def _load_weights(net: nn.Module, state: Mapping[str, Any], path: Path) -> None:
    try:
        net.load_state_dict(state["net"])
    except RuntimeError:
        raise So3poseError(f"{path}: weights do not fit the {state['candidate']} network") from None


def _check_stage1_objects(run: Path, ids: Sequence[int]) -> None:
    """A stage 1 in ``run`` must not know objects that stage 2 does not learn."""
    import json

    config = run / "config.json"
    if not config.is_file():
        return
    try:
        stage1 = [int(o) for o in json.loads(config.read_text()).get("obj_ids", [])]
    except (ValueError, TypeError, AttributeError):
        raise So3poseError(f"{config}: not a readable run config") from None
    missing = sorted(set(stage1) - set(ids))
    if missing:
        raise So3poseError(f"--out {run}: its stage 1 segments objects {missing}, which stage 2 "
                           f"would not learn ({list(ids)}; see --data, --obj-ids)")  # fmt: skip


def train_crops(cfg: CropTrainConfig, resume: bool = False) -> CropTrainer:
    """``so3pose train --stage 2``: train into ``cfg.out/stage2/`` (``cfg.out/stage2-<part>/``
    with ``--part``), write the network into ``cfg.out/stage2.pt``.

    Raises:
        So3poseError: bad input (datasets, options, a state that does not fit), one line.
    """
    run = Path(cfg.out)
    if run.exists() and not run.is_dir():
        raise So3poseError(f"--out {run}: exists and is not a folder")
    with torch_threads(cfg.threads):
        # a further part learns some objects; the main network must cover stage 1's
        state = run / ("stage2" if cfg.part is None else f"stage2-{cfg.part}")
        trainer = CropTrainer(cfg, state, resume=resume,
                              stage1_run=run if cfg.part is None else None)  # fmt: skip
        trainer.run(stage_file=run / "stage2.pt")
        print(f"wrote {run / 'stage2.pt'} (network {cfg.part_name!r}; attached to the run's "
              "checkpoints from now on; --no-stage2 to leave it out)", flush=True)  # fmt: skip
        return trainer
