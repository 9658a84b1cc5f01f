"""Can the VN encoder learn keypoint offsets from object-centred crops of the demo renders?

Usage::

    python learn_crops.py build DATASET N_FRAMES crops.npz     # as run: ds2 2000
    CROP_POINTS=1024 python learn_crops.py build ...           # denser crops
    python learn_crops.py train crops.npz STEPS [BATCH] [POINTS] # as run: 600 16 128
    ONLY=5 python learn_crops.py train crops.npz 300 16 128      # one class (the mallet)
    FGONLY=1 NONORM=1 ...                                        # object points only, no normals
    SEGW=0 CONSTLR=1 ...              # no foreground loss, constant learning rate (learn_views)
    VISMIN=0.95 ...                   # only instances at least 95 % visible

``build``: for every visible instance of the train split, two crops of 256 depth points within
1.15 x half the diameter (+3 cm) of the ground-truth centre plus N(0, 2 cm) noise, centred on
that noisy centre, with normals, the instance's visible mask (foreground) and the offsets to the
K + 1 keypoints. ``train``: VN encoder (24, 48, 48), strict equivariant head whose invariant
inputs include the class one-hot, a per-point foreground logit; L1 on the foreground points'
offsets + 0.1 x BCE; Adam 1e-3 with cosine decay, one thread. Prints the mean keypoint L1 (m) of
every 50 batches and, per class, the validation L1 against "every keypoint at the centre".
"""

import os
import sys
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
    M = int(os.environ.get("CROP_POINTS", M))  # points stored per crop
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


def train(cache: str, steps: int, B: int = 16, M: int = 128) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    z = np.load(cache)
    P, Nn, FG, T, C = (torch.from_numpy(z[k]) for k in ("P", "N", "FG", "T", "C"))
    FG = FG.float()
    if os.environ.get("VISMIN"):  # only crops of instances at least this visible
        keep = torch.from_numpy(z["V"] >= float(os.environ["VISMIN"]))
        P, Nn, FG, T, C = P[keep], Nn[keep], FG[keep], T[keep], C[keep]
    if os.environ.get("ONLY"):
        keep = torch.isin(C, torch.tensor([int(x) for x in os.environ["ONLY"].split(",")]))
        P, Nn, FG, T, C = P[keep], Nn[keep], FG[keep], T[keep], C[keep]
    n_val, n_cls, K1 = len(P) // 10, int(z["C"].max()) + 1, T.shape[1]
    enc = VNPointEncoder(k=16, channels=(24, 48, 48))
    e2i = E2ILayer(enc.out_channels, 64)
    head = EquivariantOffsetHead(64 + n_cls, enc.out_channels, K1, 128)
    seg = SegHead(64 + n_cls, 1, 64)
    mods = torch.nn.ModuleList([enc, e2i, head, seg])
    opt = torch.optim.Adam(mods.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    seg_weight = float(os.environ.get("SEGW", 0.1))
    if os.environ.get("CONSTLR"):  # constant learning rate, as learn_views.py
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0)
    g = torch.Generator().manual_seed(0)

    def forward(ix: torch.Tensor, m: int):
        if os.environ.get("FGONLY"):  # sample the object's own points only
            w = FG[ix] + 1e-3 * torch.rand(FG[ix].shape, generator=g)
            sub = torch.multinomial(w, m, replacement=True, generator=g)
        else:
            sub = torch.randperm(P.shape[1], generator=g)[:m].expand(len(ix), m)
        b = torch.arange(len(ix))[:, None]
        p, n, fg, c = P[ix][b, sub], Nn[ix][b, sub], FG[ix][b, sub], C[ix]
        t = T[ix][b[:, :, None], torch.arange(K1)[None, :, None], sub[:, None]]
        if os.environ.get("NONORM"):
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


if __name__ == "__main__":
    if sys.argv[1] == "build":
        build(sys.argv[2], int(sys.argv[3]), sys.argv[4])
    else:
        train(sys.argv[2], int(sys.argv[3]), *(int(x) for x in sys.argv[4:]))
