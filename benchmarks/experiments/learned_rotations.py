"""Learned rotations (issue 17): per-instance crop networks compared at equal CPU time.

Data: object-centred crops (:mod:`so3pose.data.crops`) of the ground-truth instances of a
rendered demo split: the visible mask's depth points, centred on their own mean, ``--store``
points per crop with normals and colours. Training crops (``--train-split``, default the demo's
train split) are made ``--crops-per-instance`` times per instance with stage-1-like segmentation
errors (mask eroded / dilated by up to ``--seg-noise`` pixels); held-out crops come from the
demo test split, once with the true visible masks ("clean") and once with the same segmentation
errors ("noisy").

Candidates (:mod:`so3pose.models.crop_nets`), both exactly SO(3)-equivariant, one network for
all demo objects conditioned on the class (known from stage 1):

- ``vn``: VN encoder (24, 48, 48) + E2I + colour/class fusion + strictly equivariant head;
- ``canon``: VN frame network (8, 16) -> Gram-Schmidt frame -> EdgeConv baseline (24, 48, 48)
  + plain head in the canonical frame, rotated back.

Training: L1 keypoint-offset loss (K + 1 = 9 offsets per point, over the points of the true
mask), Adam 1e-3 constant, batch ``--batch``, ``--points`` points drawn per crop per step,
per-crop colour gain jitter; one thread. The budget is the **process CPU time of training**
(``time.process_time()``, evaluation excluded), ``--cpu-minutes``; every ``--eval-every``
CPU-minutes the held-out crops are scored and a checkpoint is written (``--resume`` goes on
from it).

Pose: per keypoint the main mode of the votes ``point - offset`` (:func:`so3pose.voting.
mean_shift`), plus the crop centre, then ``fit_rigid`` of the model keypoints to them;
ADD(-S) (ADD-S for the symmetric bottle and step block) on the model vertices of
``models/`` against 0.1 x the diameter. Instances with fewer than 30 segmented points have no
crop and are counted as failures.

Usage::

    python benchmarks/experiments/learned_rotations.py --data DATA --build-only
    python benchmarks/experiments/learned_rotations.py --data DATA --candidate vn \
        --cpu-minutes 30 --out RUNS/vn [--resume]
    python benchmarks/experiments/learned_rotations.py --plot RUNS/vn RUNS/canon \
        --out benchmarks/results/learned_rotations

``DATA``: a demo BOP dataset (``so3pose synth`` / ``so3pose demo``: train 1500 images seed 0,
test 200 images seed 1, 240x320). The crop caches are written beside it
(``DATA/crops_<split>_<seg>.npz``).
"""

import argparse
import csv
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from so3pose.data import bop
from so3pose.data.bop_images import BopSplit
from so3pose.data.crops import make_crop, stack_crops
from so3pose.geometry.fitting import fit_rigid
from so3pose.keypoints import keypoints_with_centre, load_or_compute_keypoints
from so3pose.metrics import add_s
from so3pose.models.crop_nets import CANDIDATES, make_crop_net
from so3pose.voting import mean_shift

FIELDS = ("candidate", "cpu_min", "steps", "wall_min", "train_loss", "eval_set", "n")


def load_objects(data: Path) -> tuple[list[int], dict, dict, dict]:
    """Object ids, keypoints (K + 1, 3), model vertices and infos of the dataset's models."""
    info = bop.load_models_info(data / "models" / "models_info.json")
    ids = sorted(info)
    kps = load_or_compute_keypoints(data / "models", ids, 8)
    kp = {i: keypoints_with_centre(kps[i]) for i in ids}
    verts = {i: bop.load_model(data / "models", i).vertices for i in ids}
    return ids, kp, verts, info


def build_cache(
    data: Path, split: str, per_instance: int, seg_noise: int, store: int, seed: int
) -> Path:
    """Crops of every GT instance of a split -> ``DATA/crops_<split>_<seg_noise>.npz``."""
    out = data / f"crops_{split}_{seg_noise}px_{per_instance}x{store}.npz"
    if out.is_file():
        return out
    ids, kp, _, _ = load_objects(data)
    frames = BopSplit(data, split)
    rng = np.random.default_rng(seed)
    crops, missing, t0 = [], [], time.time()
    for i in range(len(frames)):
        f = frames[i]
        for j, inst in enumerate(f.instances):
            for r in range(per_instance):
                c = make_crop(f, inst, kp[inst.obj_id], store, rng, seg_noise)
                if c is not None:
                    crops.append((i, j, c))
                elif r == 0:
                    missing.append((i, j, inst.obj_id))
        if i % 200 == 0:
            print(
                f"{split}: frame {i}/{len(frames)}, {len(crops)} crops, {time.time() - t0:.0f} s",
                flush=True,
            )
    arrays = stack_crops([c for _, _, c in crops])
    arrays["frame"] = np.array([i for i, _, _ in crops])
    arrays["inst"] = np.array([j for _, j, _ in crops])
    arrays["missing_obj"] = np.array([o for _, _, o in missing], dtype=np.int64)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, out)
    print(f"wrote {out}: {len(crops)} crops, {len(missing)} instances without a crop", flush=True)
    return out


class Crops:
    """A crop cache as tensors, with the class index of each crop."""

    def __init__(self, path: Path, ids: list[int]) -> None:
        z = np.load(path)
        self.P, self.N, self.RGB = (torch.from_numpy(z[k]) for k in ("points", "normals", "rgb"))
        self.FG = torch.from_numpy(z["fg"]).float()
        self.KP = torch.from_numpy(z["kp"])
        self.obj = z["obj_id"]
        self.cls = torch.from_numpy(np.searchsorted(ids, self.obj))
        self.centre, self.R, self.t = z["centre"], z["R"], z["t"]
        self.missing = z["missing_obj"]

    def __len__(self) -> int:
        return len(self.P)

    def subset(self, stride: int) -> "Crops":
        """Every ``stride``-th crop (a cheaper held-out set; the missing list is kept)."""
        out = object.__new__(Crops)
        for k, v in vars(self).items():
            setattr(out, k, v if k == "missing" else v[::stride])
        return out

    def batch(self, ix: torch.Tensor, m: int, g: torch.Generator | None, jitter: bool):
        """Points, normals, colours, fg, class, keypoints of crops ``ix`` with ``m`` points."""
        b = torch.arange(len(ix))[:, None]
        n_store = self.P.shape[1]
        if g is None:  # evaluation: the first m stored points (a random draw already)
            sub = torch.arange(m).expand(len(ix), m)
        else:
            sub = torch.argsort(torch.rand(len(ix), n_store, generator=g), 1)[:, :m]
        p, n, rgb, fg = (x[ix][b, sub] for x in (self.P, self.N, self.RGB, self.FG))
        if jitter and g is not None:
            gain = 0.75 + 0.5 * torch.rand(len(ix), 1, 1, generator=g)
            gain = gain * (0.9 + 0.2 * torch.rand(len(ix), 1, 3, generator=g))
            rgb = (rgb * gain + 0.02 * torch.randn(rgb.shape, generator=g)).clamp(0, 1)
        return p, n, rgb, fg, self.cls[ix], self.KP[ix]


def offsets_target(p: torch.Tensor, kp: torch.Tensor) -> torch.Tensor:
    """(B, K1, N, 3) point minus keypoint."""
    return p[:, None] - kp[:, :, None]


def evaluate(net, crops: Crops, ids, kp, verts, info, m: int, n_missing: int) -> dict:
    """Per-object and mean ADD(-S)-0.1d (%) of the held-out crops (missing crops fail)."""
    net.eval()
    ok = []
    with torch.no_grad():
        for s in range(0, len(crops), 64):
            ix = torch.arange(s, min(s + 64, len(crops)))
            p, n, rgb, _, cls, _ = crops.batch(ix, m, None, False)
            votes = p[:, None] - net(p, n, rgb, cls)  # (B, K1, N, 3)
            B, K1 = votes.shape[:2]
            modes, _ = mean_shift(votes.reshape(B * K1, m, 3).double())
            modes = modes.reshape(B, K1, 3).numpy()
            for b, i in enumerate(ix.tolist()):
                o = int(crops.obj[i])
                R, t = fit_rigid(kp[o], modes[b] + crops.centre[i])
                err = add_s(R, t, crops.R[i], crops.t[i], verts[o], info[o].is_symmetric)
                ok.append((o, err < 0.1 * info[o].diameter))
    net.train()
    row: dict = {}
    for o in ids:
        hits = [h for oo, h in ok if oo == o]
        n_o = len(hits) + int((crops.missing == o).sum())
        row[f"obj{o}"] = 100.0 * sum(hits) / max(n_o, 1)
    row["mean"] = float(np.mean([row[f"obj{o}"] for o in ids]))
    row["n"] = len(ok) + n_missing
    return row


def train(args) -> None:
    torch.set_num_threads(1)
    data = Path(args.data)
    ids, kp, verts, info = load_objects(data)
    tr = Crops(
        build_cache(data, args.train_split, args.crops_per_instance, args.seg_noise, args.store, 0),
        ids,
    )
    tests = {
        "clean": Crops(build_cache(data, "test", 1, 0, args.store, 1), ids),
        "noisy": Crops(build_cache(data, "test", 1, args.seg_noise, args.store, 2), ids),
    }
    if args.eval_only:  # the checkpoint on the whole of both held-out sets
        curve = {"clean": tests["clean"], "noisy": tests["noisy"]}
    else:  # during training: every --eval-stride-th clean crop
        curve = {"clean": tests["clean"].subset(args.eval_stride)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    csv_path = out / ("final.csv" if args.eval_only else "curve.csv")
    torch.manual_seed(args.seed)
    net = make_crop_net(args.candidate, len(ids), kp[ids[0]].shape[0])
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    g = torch.Generator().manual_seed(args.seed)
    step, cpu_used, wall_used, losses = 0, 0.0, 0.0, []
    if args.eval_only and not ckpt_path.is_file():
        raise SystemExit(f"--eval-only: no checkpoint {ckpt_path}")
    if (args.resume or args.eval_only) and ckpt_path.is_file():
        ck = torch.load(ckpt_path, weights_only=True)
        if ck["candidate"] != args.candidate:
            raise SystemExit(f"--resume: {ckpt_path} is a {ck['candidate']!r} checkpoint")
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        g.set_state(ck["gen"])
        step, cpu_used, wall_used = ck["step"], ck["cpu_used"], ck["wall_used"]
        print(f"resumed at step {step}, {cpu_used / 60:.1f} CPU-min", flush=True)
    elif csv_path.exists():
        csv_path.unlink()
    if args.eval_only and csv_path.exists():
        csv_path.unlink()
    budget, every = 60.0 * args.cpu_minutes, 60.0 * args.eval_every
    next_eval = (np.floor(cpu_used / every) + 1) * every if step else 0.0
    print(
        f"{args.candidate}: {sum(p.numel() for p in net.parameters())} parameters, "
        f"{len(tr)} training crops, test {[len(t) for t in tests.values()]}",
        flush=True,
    )
    while True:
        if cpu_used >= next_eval or cpu_used >= budget or args.eval_only:
            rows = []
            for name, te in curve.items():
                n_missing = len(te.missing)
                r = evaluate(net, te, ids, kp, verts, info, args.points, n_missing)
                r.update(
                    candidate=args.candidate,
                    cpu_min=round(cpu_used / 60, 2),
                    steps=step,
                    wall_min=round(wall_used / 60, 2),
                    eval_set=name,
                    train_loss=round(float(np.mean(losses[-200:])), 5) if losses else "",
                )
                rows.append(r)
                print(
                    " ".join(
                        f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()
                    ),
                    flush=True,
                )
            keys = list(FIELDS) + [f"obj{o}" for o in ids] + ["mean"]
            new = not csv_path.exists()
            with csv_path.open("a", newline="") as fh:
                w = csv.DictWriter(fh, keys, extrasaction="ignore")
                if new:
                    w.writeheader()
                w.writerows(rows)
            ck = dict(
                candidate=args.candidate,
                net=net.state_dict(),
                opt=opt.state_dict(),
                gen=g.get_state(),
                step=step,
                cpu_used=cpu_used,
                wall_used=wall_used,
            )
            if not args.eval_only:
                torch.save(ck, ckpt_path.with_suffix(".tmp"))
                os.replace(ckpt_path.with_suffix(".tmp"), ckpt_path)
            if args.eval_only:
                break
            next_eval += every
            if cpu_used >= budget:
                break
        c0, w0 = time.process_time(), time.time()
        ix = torch.randint(0, len(tr), (args.batch,), generator=g)
        p, n, rgb, fg, cls, kpt = tr.batch(ix, args.points, g, True)
        err = (net(p, n, rgb, cls) - offsets_target(p, kpt)).abs().sum(-1)  # (B, K1, N)
        w = fg[:, None]
        loss = (err * w).sum() / (w.sum() * err.shape[1]).clamp(min=1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        step += 1
        cpu_used += time.process_time() - c0
        wall_used += time.time() - w0
        if step % 100 == 0:
            print(
                f"step {step} loss {np.mean(losses[-100:]):.4f} {cpu_used / 60:.1f} CPU-min",
                flush=True,
            )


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
    if not args.data or not (Path(args.data) / "models" / "models_info.json").is_file():
        sys.exit(f"--data {args.data!r}: not a BOP dataset folder (no models/models_info.json)")
    if not 1 <= args.points <= args.store:
        sys.exit(f"--points {args.points}: must be in [1, --store {args.store}]")
    if args.build_only:
        torch.set_num_threads(1)
        build_cache(
            Path(args.data),
            args.train_split,
            args.crops_per_instance,
            args.seg_noise,
            args.store,
            0,
        )
        build_cache(Path(args.data), "test", 1, 0, args.store, 1)
        build_cache(Path(args.data), "test", 1, args.seg_noise, args.store, 2)
        return
    train(args)


if __name__ == "__main__":
    main()
