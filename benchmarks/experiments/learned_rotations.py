"""Learned rotations (issue 17): per-instance crop networks compared at equal CPU time.

The training itself is the package's (:mod:`so3pose.engine.train_crops`, the code of
``so3pose train --stage 2``); this harness runs it on a demo dataset with the settings of the
study, adds the final scoring on both held-out sets (``--eval-only``) and plots the curves.

Data: object-centred crops (:mod:`so3pose.data.crop_cache`) of the ground-truth instances of a
rendered demo split: the visible mask's depth points, centred on their own mean, ``--store``
points per crop with normals and colours. Training crops (``--train-split``, default the demo's
train split) are made ``--crops-per-instance`` times per instance with stage-1-like segmentation
errors (mask eroded / dilated by up to ``--seg-noise`` pixels); held-out crops come from the
demo test split, once with the true visible masks ("clean") and once with the same segmentation
errors ("noisy").

Candidates (:mod:`so3pose.models.crop_nets`), one network for all demo objects conditioned on
the class (known from stage 1):

- ``vn``: VN encoder (24, 48, 48) + E2I + colour/class fusion + strictly equivariant head;
- ``canon``: VN frame network (8, 16) -> Gram-Schmidt frame -> EdgeConv baseline (24, 48, 48)
  + plain head in the canonical frame, rotated back;
- ``plain``: the ``canon`` network without the frame (not equivariant; the baseline).

Training (:mod:`so3pose.engine.train_crops`): L1 keypoint-offset loss (K + 1 = 9 offsets per
point, over the points of the true mask), Adam 1e-3 constant, batch ``--batch``, ``--points``
points drawn per crop per step, per-crop colour gain jitter; one thread. The budget is the
**process CPU time of training** (``time.process_time()``, evaluation excluded),
``--cpu-minutes``; every ``--eval-every`` CPU-minutes every ``--eval-stride``-th clean held-out
crop is scored (a row of ``curve.csv``) and the state ``checkpoint.pt`` is written
(``--resume`` goes on from it; without ``--resume`` an existing state is an error).

Pose: per keypoint the main mode of the votes ``point - offset`` (:func:`so3pose.voting.
mean_shift`), plus the crop centre, then ``fit_rigid`` of the model keypoints to them;
ADD(-S) (ADD-S for the symmetric bottle and step block) on the model vertices of
``models/`` against 0.1 x the diameter. Instances with fewer than 30 segmented points have no
crop and are counted as failures.

Usage::

    python benchmarks/experiments/learned_rotations.py --data DATA --build-only
    python benchmarks/experiments/learned_rotations.py --data DATA --candidate vn \
        --cpu-minutes 30 --out RUNS/vn [--resume]
    python benchmarks/experiments/learned_rotations.py --data DATA --candidate vn \
        --out RUNS/vn --eval-only                       # -> RUNS/vn/final.csv
    python benchmarks/experiments/learned_rotations.py --plot RUNS/vn RUNS/canon \
        --out benchmarks/results/learned_rotations

``DATA``: a demo BOP dataset (``so3pose synth`` / ``so3pose demo``: train 1500 images seed 0,
test 200 images seed 1, 240x320). The crop caches are written beside it
(``DATA/crops_<split>_<seg>px_<per>x<store>.npz``). ``export_crop_stage.py`` writes a run's
network as a stage-2 file; ``so3pose train --stage 2`` does both in one command.
"""

import argparse
import csv
import sys
from pathlib import Path

from so3pose.config import CropTrainConfig
from so3pose.data.crop_cache import build_crop_cache, cache_name
from so3pose.engine.train_crops import HELDOUT_SEED, TRAIN_SEED, CropTrainer, load_crop_objects
from so3pose.errors import So3poseError
from so3pose.models.crop_nets import CANDIDATES

NOISY_SEED = 2
"""Seed of the held-out crops with segmentation errors (``--eval-only``)."""


def crop_config(args: argparse.Namespace) -> CropTrainConfig:
    """The package's training configuration of these options (one thread)."""
    return CropTrainConfig(
        data=[args.data],
        out=args.out,
        candidate=args.candidate,
        train_splits=[args.train_split],
        val_split="test",
        minutes=args.cpu_minutes,
        batch_size=args.batch,
        n_points=args.points,
        store=args.store,
        crops_per_instance=args.crops_per_instance,
        seg_noise=args.seg_noise,
        lr=args.lr,
        eval_every=args.eval_every,
        eval_stride=args.eval_stride,
        threads=1,
        seed=args.seed,
    )


def build_only(args: argparse.Namespace) -> None:
    """The three crop caches (train, clean test, noisy test) in ``DATA``."""
    data = Path(args.data)
    kp = load_crop_objects(crop_config(args)).keypoints
    for split, per, seg, seed in (
        (args.train_split, args.crops_per_instance, args.seg_noise, TRAIN_SEED),
        ("test", 1, 0, HELDOUT_SEED),
        ("test", 1, args.seg_noise, NOISY_SEED),
    ):
        out = data / cache_name(split, per, seg, args.store)
        build_crop_cache(data, split, kp, out, per, seg, args.store, seed)


def train(args: argparse.Namespace) -> None:
    """Train into ``--out`` (caches in ``DATA``), or with ``--eval-only`` score its state on
    all clean and noisy held-out crops (``final.csv``)."""
    import torch

    torch.set_num_threads(1)
    data, out = Path(args.data), Path(args.out)
    trainer = CropTrainer(crop_config(args), out, args.resume or args.eval_only, [data])
    if not args.eval_only:
        trainer.run()
        return
    assert trainer.heldout is not None
    noisy = trainer.cache(data, "test", data, 1, args.seg_noise, NOISY_SEED)
    rows = trainer.evaluate({"clean": trainer.heldout, "noisy": noisy})
    final = out / "final.csv"
    final.unlink(missing_ok=True)
    trainer.append_rows(final, rows)
    print(trainer.progress_line(rows), flush=True)


def plot(run_dirs: list[str], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    rows_all = []
    for d in run_dirs:
        with (Path(d) / "curve.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        rows_all += rows
        for name, style in (("clean", "-"), ("noisy", ":")):
            r = [x for x in rows if x["eval_set"] == name]
            if r:
                ax.plot(
                    [float(x["cpu_min"]) for x in r],
                    [float(x["mean"]) for x in r],
                    style,
                    marker="o",
                    ms=3,
                    label=f"{r[0]['candidate']} ({name} masks)",
                )
    ax.axhline(60, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("training CPU minutes (one thread)")
    ax.set_ylabel("held-out mean ADD(-S)-0.1d (%)")
    ax.set_title("Crop networks on the demo test split")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=110)
    with (out / "learning_curves.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, list(rows_all[0]))
        w.writeheader()
        w.writerows(rows_all)
    print(f"wrote {out / 'learning_curves.png'} and learning_curves.csv")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", help="demo BOP dataset folder (train + test splits)")
    p.add_argument("--candidate", choices=sorted(CANDIDATES), default="canon")
    p.add_argument("--cpu-minutes", type=float, default=30.0)
    p.add_argument("--eval-every", type=float, default=4.0, help="CPU-minutes between evals")
    p.add_argument("--out", default="learned_rotations_run")
    p.add_argument("--resume", action="store_true")
    p.add_argument(
        "--eval-only",
        action="store_true",
        help="score the run's checkpoint on all clean and noisy held-out crops",
    )
    p.add_argument(
        "--eval-stride",
        type=int,
        default=2,
        help="during training, score every N-th clean held-out crop",
    )
    p.add_argument("--build-only", action="store_true", help="only write the crop caches")
    p.add_argument("--plot", nargs="+", metavar="RUN_DIR", help="plot these runs' curves")
    p.add_argument("--train-split", default="train")
    p.add_argument("--crops-per-instance", type=int, default=2)
    p.add_argument("--seg-noise", type=int, default=2, help="mask erode/dilate radius, px")
    p.add_argument("--store", type=int, default=256, help="points stored per crop")
    p.add_argument("--points", type=int, default=128, help="points per crop per step")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    if args.plot:
        plot(args.plot, Path(args.out))
        return
    if not args.data:
        sys.exit("--data: give the demo BOP dataset folder")
    try:
        build_only(args) if args.build_only else train(args)
    except So3poseError as e:
        sys.exit(f"learned_rotations.py: {e}")


if __name__ == "__main__":
    main()
