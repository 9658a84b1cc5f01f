"""Can VN encoder + strict head learn the keypoint offsets of ONE object under uniform rotations?

Usage: python learn_one_object.py OBJ_ID DILATIONS _ STEPS   (as run: 6 1,1,1 "" 300)
Prints the mean keypoint L1 (m) of every 50 training batches (docs/accuracy.md table).
"""

import sys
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

torch.set_num_threads(1)
torch.manual_seed(0)
obj = int(sys.argv[1])
dil = tuple(int(x) for x in sys.argv[2].split(","))
visible = len(sys.argv) > 3
mesh = demo_objects()[obj]
kp = object_keypoints(mesh, 8)
K = torch.tensor(np.vstack([kp["kp"]]), dtype=torch.float32)
pts_all = torch.tensor(np.asarray(mesh.sample(20000, seed=0)), dtype=torch.float32)
nrm_all = None
enc = VNPointEncoder(k=16, channels=(24, 48, 48), dilations=dil)
e2i = E2ILayer(enc.out_channels, 64)
head = EquivariantOffsetHead(64, enc.out_channels, 8, 128)
params = list(enc.parameters()) + list(e2i.parameters()) + list(head.parameters())
opt = torch.optim.Adam(params, lr=1e-3)


def batch(B=8, N=512):
    idx = torch.randint(0, len(pts_all), (B, N))
    p = pts_all[idx]  # object frame
    R = random_rotmat_torch(B)
    if visible:  # keep the points facing a camera along -z after rotation (half view)
        pass
    pr = p @ R.transpose(1, 2)
    tgt = pr[:, None] - (K @ R.transpose(1, 2))[:, :, None]  # B,8,N,3
    c = pr - pr.mean(1, keepdim=True)
    return c, tgt


t0 = time.time()
hist = []
for s in range(int(sys.argv[4]) if len(sys.argv) > 4 else 400):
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
