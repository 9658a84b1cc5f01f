"""Can the VN encoder learn keypoint offsets from object-centred crops of the demo renders?

Usage (``build --help``, ``train --help`` list the options)::

    python learn_crops.py build DATASET N_FRAMES crops.npz      # as run: ds2 2000
    python learn_crops.py build ... --crop-points 1024          # denser crops
    python learn_crops.py train crops.npz STEPS [--batch 16] [--points 128]  # as run: 600
    python learn_crops.py train crops.npz 300 --only 5          # one class (the mallet)
    ... --fg-only --no-normals                                  # object points only, no normals
    ... --seg-weight 0 --constant-lr  # no foreground loss, constant learning rate (learn_views)
    ... --vis-min 0.95                # only instances at least 95 % visible

``build``: for every visible instance of the train split, two crops of 256 depth points within
1.15 x half the diameter (+3 cm) of the ground-truth centre plus N(0, 2 cm) noise, centred on
that noisy centre, with normals, the instance's visible mask (foreground) and the offsets to the
K + 1 keypoints. ``train``: VN encoder (24, 48, 48), strict equivariant head whose invariant
inputs include the class one-hot, a per-point foreground logit; L1 on the foreground points'
offsets + 0.1 x BCE; Adam 1e-3 with cosine decay, one thread. Prints the mean keypoint L1 (m) of
every 50 batches and, per class, the validation L1 against "every keypoint at the centre".
"""

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from so3pose.data import bop
from so3pose.data.bop_images import BopSplit
from so3pose.geometry.camera import backproject_pixels
from so3pose.geometry.normals import normals_at_pixels
from so3pose.keypoints import load_or_compute_keypoints
from so3pose.nn.e2i import E2ILayer
from so3pose.nn.heads import EquivariantOffsetHead, SegHead
from so3pose.nn.knn import knn_indices
from so3pose.nn.vn_encoder import VNPointEncoder


def build(dataset: str, n_frames: int, out: str, M: int = 256, jitter: float = 0.02) -> None:
    """Write the crops of the first ``n_frames`` train frames (``M`` points each) to ``out``."""
    split = BopSplit(dataset, "train")
    info = bop.load_models_info(Path(dataset) / "models" / "models_info.json")
    ids = sorted(info)
    kps = load_or_compute_keypoints(Path(dataset) / "models", ids, 8)
    rng = np.random.default_rng(0)
    keys = ("P", "N", "FG", "T", "C", "V")
    rows: dict[str, list] = {k: [] for k in keys}
    for i in range(min(n_frames, len(split))):
        f = split[i]
        pix = np.flatnonzero(f.depth.reshape(-1) > 0)
        pts = backproject_pixels(f.depth, f.K, pix)
        for inst in f.instances:
            if inst.mask_visib.sum() < 30:
                continue
            kp = np.vstack([kps[inst.obj_id]["kp"], kps[inst.obj_id]["ctr"][None]])
            kc = kp @ inst.R.T + inst.t
            r = 0.5 * info[inst.obj_id].diameter * 1.15
            for _ in range(2):
                c0 = kc[-1] + rng.normal(0, jitter, 3)
                near = np.flatnonzero(np.linalg.norm(pts - c0, axis=1) < r + 0.03)
                if len(near) < 30:
                    continue
                sel = near[rng.choice(len(near), M, replace=len(near) < M)]
                rows["P"].append((pts[sel] - c0).astype(np.float32))
                rows["N"].append(normals_at_pixels(f.depth, f.K, pix[sel]).astype(np.float32))
                rows["FG"].append(inst.mask_visib.reshape(-1)[pix[sel]])
                rows["T"].append((kc[:, None] - pts[sel][None]).astype(np.float32))
                rows["C"].append(ids.index(inst.obj_id))
                rows["V"].append(inst.visib_fract)
    np.savez(out, **{k: np.stack(v) if k not in "CV" else np.array(v) for k, v in rows.items()})


def train(
    cache: str,
    steps: int,
    B: int = 16,
    M: int = 128,
    only: list[int] | None = None,
    vis_min: float | None = None,
    seg_weight: float = 0.1,
    constant_lr: bool = False,
    fg_only: bool = False,
    no_normals: bool = False,
) -> None:
    """Train on the crops of ``cache``: batches of ``B`` crops of ``M`` points (see module)."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    z = np.load(cache)
    P, Nn, FG, T, C = (torch.from_numpy(z[k]) for k in ("P", "N", "FG", "T", "C"))
    FG = FG.float()
    if vis_min is not None:  # only crops of instances at least this visible
        keep = torch.from_numpy(z["V"] >= vis_min)
        P, Nn, FG, T, C = P[keep], Nn[keep], FG[keep], T[keep], C[keep]
    if only:
        keep = torch.isin(C, torch.tensor(only))
        P, Nn, FG, T, C = P[keep], Nn[keep], FG[keep], T[keep], C[keep]
    n_val, n_cls, K1 = len(P) // 10, int(z["C"].max()) + 1, T.shape[1]
    enc = VNPointEncoder(k=16, channels=(24, 48, 48))
    e2i = E2ILayer(enc.out_channels, 64)
    head = EquivariantOffsetHead(64 + n_cls, enc.out_channels, K1, 128)
    seg = SegHead(64 + n_cls, 1, 64)
    mods = torch.nn.ModuleList([enc, e2i, head, seg])
    opt = torch.optim.Adam(mods.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    if constant_lr:  # constant learning rate, as learn_views.py
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0)
    g = torch.Generator().manual_seed(0)

    def forward(ix: torch.Tensor, m: int):
        if fg_only:  # sample the object's own points only
            w = FG[ix] + 1e-3 * torch.rand(FG[ix].shape, generator=g)
            sub = torch.multinomial(w, m, replacement=True, generator=g)
        else:
            sub = torch.randperm(P.shape[1], generator=g)[:m].expand(len(ix), m)
        b = torch.arange(len(ix))[:, None]
        p, n, fg, c = P[ix][b, sub], Nn[ix][b, sub], FG[ix][b, sub], C[ix]
        t = T[ix][b[:, :, None], torch.arange(K1)[None, :, None], sub[:, None]]
        if no_normals:
            n = n * 0
        f = enc(p, n, knn_idx=knn_indices(p, enc.graph_k))
        onehot = F.one_hot(c, n_cls).float()[:, :, None].expand(-1, -1, m)
        s = torch.cat([e2i(f), onehot], 1)
        o, logits = head(s, f), seg(s)
        w = fg[:, None, :, None]
        l_kp = ((o - t).abs().sum(-1, keepdim=True) * w).sum() / (w.sum() * K1).clamp(min=1)
        l_seg = F.binary_cross_entropy_with_logits(logits[:, 1] - logits[:, 0], fg)
        base = ((t - t[:, -1:]).abs().sum(-1, keepdim=True) * w).sum() / (w.sum() * K1)
        return l_kp, l_seg, base

    t0, hist = time.time(), []
    for step in range(steps):
        ix = n_val + torch.randint(0, len(P) - n_val, (B,), generator=g)
        l_kp, l_seg, _ = forward(ix, M)
        opt.zero_grad()
        (l_kp + seg_weight * l_seg).backward()
        opt.step()
        sched.step()
        hist.append((l_kp.item(), l_seg.item()))
        if step % 50 == 49:
            h = np.mean(hist[-50:], 0)
            print(f"{step + 1} kp {h[0]:.4f} seg {h[1]:.4f} {time.time() - t0:.0f}s", flush=True)
    mods.eval()
    with torch.no_grad():
        for c in range(n_cls):
            ii = torch.nonzero(C[:n_val] == c)[:, 0][:64]
            if len(ii):
                l_kp, _, base = forward(ii, M)
                print(f"class {c} val kp {l_kp.item():.4f} centre-only {base.item():.4f}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="cut the crops of a rendered train split into a cache")
    b.add_argument("dataset", help="BOP dataset folder with a train split")
    b.add_argument("n_frames", type=int, help="first frames of the train split to use")
    b.add_argument("out", help="output .npz cache")
    b.add_argument("--crop-points", type=int, default=256, metavar="M",
                   help="depth points stored per crop (256)")  # fmt: skip
    t = sub.add_parser("train", help="train the VN encoder and head on a crop cache")
    t.add_argument("cache", help="a .npz cache of build")
    t.add_argument("steps", type=int, help="training steps")
    t.add_argument("--batch", type=int, default=16, metavar="B", help="crops per batch (16)")
    t.add_argument("--points", type=int, default=128, metavar="M",
                   help="points sampled per crop (128)")  # fmt: skip
    t.add_argument("--only", type=lambda v: [int(x) for x in v.split(",")], default=None,
                   metavar="C[,C...]", help="only these classes (0-based index of the sorted "
                   "object ids; 5: the mallet)")  # fmt: skip
    t.add_argument("--vis-min", type=float, default=None, metavar="F",
                   help="only crops of instances at least this visible (visib_fract)")  # fmt: skip
    t.add_argument("--seg-weight", type=float, default=0.1, metavar="W",
                   help="weight of the foreground BCE (0.1)")  # fmt: skip
    t.add_argument("--constant-lr", action="store_true",
                   help="constant learning rate instead of the cosine decay")  # fmt: skip
    t.add_argument("--fg-only", action="store_true", help="sample the object's own points only")
    t.add_argument("--no-normals", action="store_true", help="zero normals")
    a = p.parse_args(argv)
    if a.command == "build":
        build(a.dataset, a.n_frames, a.out, M=a.crop_points)
    else:
        train(a.cache, a.steps, a.batch, a.points, only=a.only, vis_min=a.vis_min,
              seg_weight=a.seg_weight, constant_lr=a.constant_lr, fg_only=a.fg_only,
              no_normals=a.no_normals)  # fmt: skip


if __name__ == "__main__":
    main()
