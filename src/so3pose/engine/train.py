"""The training loop of ``so3pose train`` (single process or DDP through ``torchrun``).

Adam with a progress-driven learning rate (:mod:`so3pose.engine.schedule`), mixed precision on
CUDA, a resumable sampler, a JSONL metrics log, and atomic ``last.pt`` / ``best.pt`` checkpoints
(:mod:`so3pose.engine.checkpoint`). ``best.pt`` keeps the lowest validation loss (or, without a
validation split, the lowest mean training loss of an epoch).
"""

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

from so3pose.config import TrainConfig
from so3pose.engine import RunPaths
from so3pose.engine.checkpoint import (
    load_checkpoint,
    load_model_state,
    resolve_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from so3pose.engine.distributed import (
    DistInfo,
    ResumableSampler,
    all_reduce_mean,
    barrier,
    broadcast_flag,
    broadcast_float,
    min_over_ranks,
    setup_distributed,
    teardown_distributed,
)
from so3pose.engine.logging_utils import JsonlLogger, write_json_atomic
from so3pose.engine.run_folder import (
    build_datasets,
    checkpoint_meta,
    model_config_dict,
    prepare_run,
    resolve_objects,
    write_run_config,
)
from so3pose.engine.schedule import LRSchedule
from so3pose.errors import So3poseError

LOSS_KEYS = ("total", "seg", "kp", "ctr", "so3")


class LossModule(nn.Module):
    """Wraps a PoseNet so that forward + loss run inside one (DDP) forward call."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model: Any = model

    def forward(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        return self.model.compute_losses(batch, self.model(batch))


def to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    """Move the tensors of a Batch dict to ``device`` (lists such as ``gt`` stay)."""
    nb = device.type == "cuda"
    return {k: v.to(device, non_blocking=nb) if torch.is_tensor(v) else v for k, v in batch.items()}


def _loss_vector(losses: dict[str, torch.Tensor]) -> torch.Tensor:
    return torch.stack(
        [losses[k].detach().float() if k in losses else torch.zeros(()) for k in LOSS_KEYS]
    )


class Trainer:
    """State of one training run; :meth:`run` trains until the budget is spent."""

    def __init__(self, cfg: TrainConfig, resume: bool, info: DistInfo):
        cfg = dataclasses.replace(cfg, n_points=cfg.resolved_n_points)  # saved resolved
        self.cfg, self.info = cfg, info
        self.paths = RunPaths(Path(cfg.out))
        from so3pose.models import build_model, build_model_from_config, model_config

        overrides = {"n_keypoints": cfg.n_keypoints, **cfg.model_overrides}
        try:  # bad model options fail before anything is written into the run folder
            model_config(cfg.model, **overrides)
        except (TypeError, ValueError) as e:
            raise So3poseError(f"--model {cfg.model} with overrides {overrides}: {e}") from None
        init_src, init_ckpt = (None, None) if cfg.init is None else self._init_checkpoint(cfg.init)
        self.run_info = prepare_run(cfg, resume, info)  # (a bad --init failed just above, too)
        if init_src is not None and init_ckpt is not None:
            self._take_over_keypoints(init_src, init_ckpt)
        torch.manual_seed(cfg.seed)
        overrides = {"n_objects": len(self.run_info.obj_ids), **overrides}
        try:
            if init_ckpt is not None:  # the architecture of the weights we start from
                self.model = build_model_from_config(init_ckpt["model_config"]).to(info.device)
            else:
                self.model = build_model(cfg.model, **overrides).to(info.device)
        except (TypeError, ValueError) as e:
            raise So3poseError(f"--model {cfg.model} with overrides {overrides}: {e}") from None
        self.model_config = model_config_dict(self.model)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=cfg.lr_min, weight_decay=cfg.weight_decay
        )
        self.schedule = LRSchedule(cfg.lr_schedule, cfg.lr_min, cfg.lr_max, cfg.n_cycles)
        cuda = info.device.type == "cuda"
        self.use_amp = bool(cfg.amp and cuda)
        self.amp_dtype = (
            torch.bfloat16 if cuda and torch.cuda.is_bf16_supported() else torch.float16
        )
        self.scaler = torch.amp.GradScaler(
            "cuda", enabled=self.use_amp and self.amp_dtype == torch.float16
        )
        self.train_set, self.val_set = build_datasets(cfg, self.run_info)
        if len(self.train_set) == 0:
            raise So3poseError(f"--data {cfg.data}: no training frames found")
        self.sampler = ResumableSampler(
            self.train_set, num_replicas=info.world_size, rank=info.rank, seed=cfg.seed
        )
        self.steps_per_epoch = max(1, math.ceil(self.sampler.num_samples / cfg.batch_size))
        self.step = self.epoch = self.epoch_step = 0
        self.elapsed = 0.0
        self.best_metric: float | None = None
        self.running: torch.Tensor | None = None
        self.logger = JsonlLogger(self.paths.log, enabled=info.is_main)
        if resume:
            self._resume()  # before config.json is rewritten: a mismatch leaves the run intact
        elif init_ckpt is not None:
            load_model_state(self.model, init_ckpt, str(cfg.init))
            self.logger.log("init", source=str(cfg.init), step=init_ckpt.get("step"))
        if info.is_main:
            write_run_config(cfg, self.run_info, self.model_config)
        self.net: nn.Module = LossModule(self.model)
        if info.distributed:
            # Every parameter gets a gradient in every variant (checked for small, E, E+F,
            # baseline, strict head), so DDP needs no unused-parameter search.
            self.net = nn.parallel.DistributedDataParallel(
                self.net, device_ids=[info.device.index] if cuda else None
            )

    # -- budget -------------------------------------------------------------------------------
    @property
    def total_steps(self) -> int | None:
        if self.cfg.steps is not None:
            return self.cfg.steps
        if self.cfg.epochs is not None:
            return self.cfg.epochs * self.steps_per_epoch
        return None

    def progress(self) -> float:
        """Training progress in [0, 1]: steps done (``--steps``), batches consumed
        (``--epochs``: skipped frames do not prolong it) or time spent (``--minutes``)."""
        if self.cfg.steps is not None:
            return self.step / self.cfg.steps
        if self.cfg.epochs is not None:
            done = self.epoch * self.steps_per_epoch + self.epoch_step
            return done / (self.cfg.epochs * self.steps_per_epoch)
        assert self.cfg.minutes is not None
        # Clocks differ between ranks: rank 0's time decides (same rate and stop everywhere).
        return broadcast_float(self.elapsed / (60.0 * self.cfg.minutes), self.info)

    def done(self) -> bool:
        return broadcast_flag(self.progress() >= 1.0, self.info)

    # -- checkpoints --------------------------------------------------------------------------
    def _resume(self) -> None:
        if not self.paths.last.is_file():
            raise So3poseError(f"--resume: no checkpoint to resume in {self.paths.last}")
        ckpt = load_checkpoint(self.paths.last, expected_model_config=self.model_config)
        load_model_state(self.model, ckpt, str(self.paths.last))
        self.optimizer.load_state_dict(ckpt["optimizer"])
        if ckpt.get("scaler"):
            self.scaler.load_state_dict(ckpt["scaler"])
        self.step, self.epoch = int(ckpt["step"]), int(ckpt["epoch"])
        self.epoch_step = int(ckpt["epoch_step"])
        self.elapsed = float(ckpt["elapsed_s"])
        self.best_metric = ckpt.get("best_metric")
        if ckpt.get("rng") is not None and self.info.world_size == ckpt.get("world_size", 1):
            set_rng_state(ckpt["rng"])
        if self.epoch_step >= self.steps_per_epoch:
            self.epoch, self.epoch_step = self.epoch + 1, 0
        self.logger.log("resume", step=self.step, epoch=self.epoch, epoch_step=self.epoch_step)

    def _init_checkpoint(self, source: str) -> tuple[Path, dict[str, Any]]:
        """The checkpoint of ``--init`` and its path, checked before anything is written: same
        model name and object ids as this run, ``n_keypoints`` keypoints per object.

        The run's model is built from its config (``--model-arg`` overrides are not applied)
        and the run takes over its keypoints (:meth:`_take_over_keypoints`).
        """
        try:
            src = resolve_checkpoint(source)
            ckpt = load_checkpoint(src)
        except So3poseError as e:
            raise So3poseError(f"--init: {e}") from None
        name = ckpt.get("model_config", {}).get("name", ckpt.get("model_name"))
        if name != self.cfg.model:
            raise So3poseError(f"--init {src}: a {name!r} model; this run trains {self.cfg.model}")
        own_ids = [int(i) for i in resolve_objects(self.cfg)[0]]
        if [int(i) for i in ckpt.get("obj_ids", [])] != own_ids:
            raise So3poseError(
                f"--init {src}: trained on objects {ckpt.get('obj_ids')}, this run has {own_ids}"
            )
        kps, shape = ckpt.get("keypoints", {}), (self.cfg.n_keypoints + 1, 3)
        if any(tuple(getattr(kps.get(str(i)), "shape", ())) != shape for i in own_ids):
            raise So3poseError(f"--init {src}: not {self.cfg.n_keypoints} keypoints per object")
        return src, ckpt

    def _take_over_keypoints(self, src: Path, ckpt: dict[str, Any]) -> None:
        """Make the ``--init`` checkpoint's keypoints this run's (the offsets it learned point at
        them; keypoints computed from a re-exported mesh may differ): ``run_info.keypoints``
        and the run's keypoint cache, before the training targets are built."""
        import numpy as np

        from so3pose.keypoints import read_keypoints_json

        kps = {
            i: np.asarray(ckpt["keypoints"][str(i)], dtype=np.float64)
            for i in self.run_info.obj_ids
        }
        for i, k in kps.items():
            self.run_info.keypoints[i] = {"kp": k[:-1], "ctr": k[-1]}
        if self.info.is_main and self.paths.keypoints.is_file():
            cache = read_keypoints_json(self.paths.keypoints)
            for i, k in kps.items():
                entry = cache["objects"][str(i)][str(self.cfg.n_keypoints)]
                entry.update(kp=k[:-1].tolist(), ctr=k[-1].tolist(), source=str(src))
            write_json_atomic(self.paths.keypoints, cache)

    def save(self, path) -> None:
        if not self.info.is_main:
            return
        save_checkpoint(
            path,
            model_name=self.cfg.model,
            model_config=self.model_config,
            model=self.model.state_dict(),
            optimizer=self.optimizer.state_dict(),
            scheduler=self.schedule.state_dict(),
            scaler=self.scaler.state_dict(),
            step=self.step,
            epoch=self.epoch,
            epoch_step=self.epoch_step,
            elapsed_s=self.elapsed,
            best_metric=self.best_metric,
            rng=rng_state(),
            world_size=self.info.world_size,
            train_config=self.cfg.to_dict(),
            **checkpoint_meta(self.run_info),
        )

    def consider_best(self, metric: float) -> None:
        if self.info.is_main and math.isfinite(metric):
            if self.best_metric is None or metric < self.best_metric:
                self.best_metric = metric
                self.save(self.paths.best)

    # -- steps --------------------------------------------------------------------------------
    def train_step(self, batch: dict[str, Any]) -> torch.Tensor | None:
        """One optimizer step; ``None`` when some rank's batch was empty (all skip it)."""
        n_local = int(batch.get("batch_size", len(batch.get("points", []))))
        if min_over_ranks(n_local, self.info) == 0:
            return None
        lr = self.schedule.apply(self.optimizer, self.progress())
        batch = to_device(batch, self.info.device)
        self.optimizer.zero_grad(set_to_none=True)
        with torch.autocast(self.info.device.type, dtype=self.amp_dtype, enabled=self.use_amp):
            losses = self.net(batch)
        self.scaler.scale(losses["total"]).backward()
        self.scaler.unscale_(self.optimizer)
        # Gradients are all-reduced already, so every rank takes the same decision.
        finite = all(
            p.grad is None or bool(torch.isfinite(p.grad).all()) for p in self.model.parameters()
        )
        if finite:
            self.scaler.step(self.optimizer)
        self.scaler.update()
        values = all_reduce_mean(_loss_vector(losses).cpu(), self.info)
        self.last_lr, self.last_finite = lr, finite
        return values

    @torch.no_grad()
    def validate(self) -> float | None:
        if self.val_set is None:
            return None
        metric = None
        if self.info.is_main:
            from so3pose.data.dataset import collate

            self.model.eval()
            loader = DataLoader(
                self.val_set,
                batch_size=self.cfg.batch_size,
                shuffle=False,
                num_workers=min(self.cfg.workers, 2),
                collate_fn=collate,
            )
            sums, n = torch.zeros(len(LOSS_KEYS)), 0
            for batch in loader:
                batch = to_device(batch, self.info.device)
                with torch.autocast(
                    self.info.device.type, dtype=self.amp_dtype, enabled=self.use_amp
                ):
                    losses = self.model.compute_losses(batch, self.model(batch))
                bs = int(batch["points"].shape[0])
                sums += _loss_vector(losses).cpu() * bs
                n += bs
            self.model.train()
            means = (sums / max(n, 1)).tolist()
            self.logger.log(
                "val",
                step=self.step,
                epoch=self.epoch,
                n_frames=n,
                **{f"loss_{k}": v for k, v in zip(LOSS_KEYS, means, strict=True)},
            )
            metric = means[0]
            self.consider_best(metric)
        barrier(self.info)
        return metric

    def _log_step(self, values: torch.Tensor, pbar) -> None:
        losses = {f"loss_{k}": float(v) for k, v in zip(LOSS_KEYS, values, strict=True)}
        self.logger.log(
            "train", step=self.step, epoch=self.epoch, lr=self.last_lr, finite=self.last_finite,
            elapsed_s=round(self.elapsed, 3), **losses,
        )  # fmt: skip
        if pbar is not None:
            self.running = values if self.running is None else 0.9 * self.running + 0.1 * values
            post = {k: f"{float(v):.3f}" for k, v in zip(LOSS_KEYS, self.running, strict=True)}
            pbar.update(1)
            pbar.set_postfix(post | {"lr": f"{self.last_lr:.1e}"})

    def _end_epoch(self, epoch_sum: float, epoch_n: int) -> None:
        if epoch_n == 0 and self.epoch_step > 0:
            raise So3poseError(
                f"--data {', '.join(self.cfg.data)}: no usable training frame in a whole epoch "
                "(every frame skipped: unreadable, or fewer than 400 valid depth points)"
            )
        self.epoch, self.epoch_step = self.epoch + 1, 0
        if self.cfg.val_every is None:
            metric = self.validate()
            if metric is None and epoch_n:
                mean = torch.tensor(epoch_sum / epoch_n)
                self.consider_best(float(all_reduce_mean(mean, self.info)))
        self.save(self.paths.last)

    def run_epoch(self, pbar) -> bool:
        """Train on the rest of the current epoch; returns True when the budget is spent."""
        from so3pose.data.dataset import collate

        cfg = self.cfg
        self.train_set.set_epoch(self.epoch)
        self.sampler.set_epoch(self.epoch)
        self.sampler.set_start(self.epoch_step * cfg.batch_size)
        loader = DataLoader(
            self.train_set, batch_size=cfg.batch_size, sampler=self.sampler,
            num_workers=cfg.workers, collate_fn=collate, drop_last=False,
            pin_memory=self.info.device.type == "cuda",
        )  # fmt: skip
        epoch_sum, epoch_n = 0.0, 0
        t_last = time.monotonic()
        for batch in loader:
            values = self.train_step(batch)
            now = time.monotonic()
            self.elapsed, t_last = self.elapsed + now - t_last, now
            self.epoch_step += 1  # batches consumed (what the sampler skips on resume)
            if values is not None:
                self.step += 1
                epoch_sum, epoch_n = epoch_sum + float(values[0]), epoch_n + 1
                self._log_step(values, pbar)
                if self.step % cfg.ckpt_every == 0:
                    self.save(self.paths.last)
                if cfg.val_every is not None and self.step % cfg.val_every == 0:
                    self.validate()
            if self.done():
                if self.epoch_step >= self.steps_per_epoch:
                    self._end_epoch(epoch_sum, epoch_n)
                elif cfg.val_every is None:
                    self.validate()  # the budget ended mid-epoch: validate the final weights
                return True
        self._end_epoch(epoch_sum, epoch_n)
        return self.done()

    def run(self) -> None:
        """Train until the budget is spent; ``last.pt`` is written at the end (and on Ctrl-C)."""
        pbar = None
        if self.info.is_main:
            from tqdm import tqdm

            pbar = tqdm(total=self.total_steps, initial=self.step, unit="step",
                        dynamic_ncols=True, desc=f"train {self.cfg.model}")  # fmt: skip
        self.running = None
        self.model.train()
        try:
            stop = self.done()
            while not stop:
                stop = self.run_epoch(pbar)
            self.save(self.paths.last)
            if self.best_metric is None:
                self.save(self.paths.best)
        except KeyboardInterrupt:
            self.save(self.paths.last)
            raise
        finally:
            if pbar is not None:
                pbar.close()
            self.logger.close()


def train(cfg: TrainConfig, resume: bool = False) -> nn.Module:
    """Train as configured; returns the trained (unwrapped) model of this rank."""
    info = setup_distributed(cfg.device)
    try:
        trainer = Trainer(cfg, resume, info)
        trainer.run()
        barrier(info)
        return trainer.model
    finally:
        teardown_distributed()
