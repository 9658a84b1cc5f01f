"""Scene-like: 3 demo objects side by side, uniform rotations; VN encoder + strict head.

Usage::

    python benchmarks/experiments/learn_scene.py {scene,region} STEPS
    # as run: scene 300, region 300

``scene``: the encoder with its global feature; ``region``: without it, plus a VN feature pooled
over 64 of each point's 128 nearest neighbours. Prints the mean keypoint L1 (m) of every 50
training batches.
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
from so3pose.nn.knn import gather_neighbors, knn_indices
from so3pose.nn.vn_encoder import VNPointEncoder
from so3pose.nn.vn_layers import VNLinearLeakyReLU


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("mode", choices=("scene", "region"), help="context of each point's feature")
    p.add_argument("steps", type=int, help="training steps, batches of 8")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    mode = args.mode
    steps = args.steps
    meshes = demo_objects()
    ids = [3, 4, 6]
    KP = {i: torch.tensor(object_keypoints(meshes[i], 8)["kp"], dtype=torch.float32) for i in ids}
    PTS = {
        i: torch.tensor(np.asarray(meshes[i].sample(20000, seed=0)), dtype=torch.float32)
        for i in ids
    }
    enc = VNPointEncoder(
        k=16, channels=(24, 48, 48), global_feature=(mode == "scene"), dilations=(1, 2, 4)
    )
    cv = enc.out_channels + (48 if mode == "region" else 0)
    reg = VNLinearLeakyReLU(120, 48) if mode == "region" else None
    e2i = E2ILayer(cv, 64)
    head = EquivariantOffsetHead(64, cv, 8, 128)
    params = (
        list(enc.parameters())
        + list(e2i.parameters())
        + list(head.parameters())
        + (list(reg.parameters()) if reg else [])
    )
    opt = torch.optim.Adam(params, lr=1e-3)

    def batch(B=8, n=340):
        P = []
        T = []
        for _b in range(B):
            pp = []
            tt = []
            offs = (
                torch.tensor([[-0.12, 0, 0], [0.0, 0.0, 0], [0.12, 0, 0]])
                + torch.randn(3, 3) * 0.02
            )
            for j, i in enumerate(ids):
                p = PTS[i][torch.randint(0, 20000, (n,))]
                R = random_rotmat_torch(1)[0]
                pr = p @ R.T + offs[j]
                tt.append(pr[None] - (KP[i] @ R.T + offs[j])[:, None])
                pp.append(pr)
            P.append(torch.cat(pp))
            T.append(torch.cat(tt, 1))
        P = torch.stack(P)
        T = torch.stack(T)
        Rg = random_rotmat_torch(B)
        P = P @ Rg.transpose(1, 2)
        T = T @ Rg[:, None].transpose(-1, -2)
        return P - P.mean(1, keepdim=True), T

    t0 = time.time()
    hist = []
    for s in range(steps):
        c, tgt = batch()
        idx = knn_indices(c, 128)
        f = enc(c, torch.zeros_like(c), knn_idx=idx)
        if reg is not None:
            r = gather_neighbors(reg(f[:, :120]), idx[:, :, ::2]).mean(-1)  # mean over 64 of 128 nn
            f = torch.cat([f, r], 1)
        o = head(e2i(f), f)
        loss = (o - tgt).abs().sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append(loss.item())
        if s % 50 == 49:
            print(
                mode,
                s + 1,
                round(np.mean(hist[-50:]), 4),
                "mag",
                round(tgt.abs().sum(-1).mean().item(), 4),
                f"{time.time() - t0:.0f}s",
                flush=True,
            )


if __name__ == "__main__":
    main()
