"""Can VN encoder + strict head learn the keypoint offsets of ONE object under uniform rotations?

Usage::

    python benchmarks/experiments/learn_one_object.py OBJ_ID DILATIONS [--steps 400]
    # as run: 6 1,1,1 --steps 300

Prints the mean keypoint L1 (m) of every 50 training batches (docs/experiments.md table).
"""

import argparse
import time

import numpy as np
import torch

from so3pose.data.objects import demo_objects
from so3pose.geometry.rotations import random_rotmat_torch
from so3pose.keypoints import object_keypoints
from so3pose.nn.e2i import E2ILayer
from so3pose.nn.heads import EquivariantOffsetHead
from so3pose.nn.knn import knn_indices
from so3pose.nn.vn_encoder import VNPointEncoder


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("obj_id", type=int, help="demo object id (6: the mallet)")
    p.add_argument("dilations", type=lambda v: tuple(int(x) for x in v.split(",")),
                   help="k-NN dilation of each VN edge-conv layer, e.g. 1,1,1")  # fmt: skip
    p.add_argument("--steps", type=int, default=400, help="training steps, batches of 8 (400)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    mesh = demo_objects()[args.obj_id]
    kp = object_keypoints(mesh, 8)
    K = torch.tensor(np.vstack([kp["kp"]]), dtype=torch.float32)
    pts_all = torch.tensor(np.asarray(mesh.sample(20000, seed=0)), dtype=torch.float32)
    enc = VNPointEncoder(k=16, channels=(24, 48, 48), dilations=args.dilations)
    e2i = E2ILayer(enc.out_channels, 64)
    head = EquivariantOffsetHead(64, enc.out_channels, 8, 128)
    params = list(enc.parameters()) + list(e2i.parameters()) + list(head.parameters())
    opt = torch.optim.Adam(params, lr=1e-3)

    def batch(B=8, N=512):
        idx = torch.randint(0, len(pts_all), (B, N))
        p = pts_all[idx]  # object frame
        R = random_rotmat_torch(B)
        pr = p @ R.transpose(1, 2)
        tgt = pr[:, None] - (K @ R.transpose(1, 2))[:, :, None]  # B,8,N,3
        c = pr - pr.mean(1, keepdim=True)
        return c, tgt

    t0 = time.time()
    hist = []
    for s in range(args.steps):
        c, tgt = batch()
        nrm = torch.nn.functional.normalize(torch.randn_like(c), dim=-1) * 0  # no normals
        idx = knn_indices(c, enc.graph_k)
        f = enc(c, nrm, knn_idx=idx)
        inv = e2i(f)
        o = head(inv, f)
        loss = (o - tgt).abs().sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append(loss.item())
        if s % 50 == 49:
            print(
                s + 1,
                round(np.mean(hist[-50:]), 4),
                "target mag",
                round(tgt.abs().sum(-1).mean().item(), 4),
                f"{time.time() - t0:.0f}s",
                flush=True,
            )


if __name__ == "__main__":
    main()
