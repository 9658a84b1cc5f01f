"""What makes rotations hard to learn: partial views, noise, an unknown centre, few points?

Usage: ``VIEW=full|half|half_noise|half_noise_jitter|raycast_noise_jitter [POINTS=512] python
learn_views.py OBJ_ID
STEPS`` (as run: 6 300, one thread; ``POINTS``: points per cloud). Like ``learn_one_object.py``
(VN encoder (24, 48, 48) + strict head, batch 8, Adam 1e-3, the mallet), with the sampled
surface points restricted to those facing the camera after the random rotation (``half``:
normal . z < 0, self-occlusion ignored), plus N(0, 2 mm) point noise (``_noise``), plus the
cloud centred on its own mean with N(0, 2 cm) jitter instead of the object's surface mean
(``_jitter``); ``raycast``: the visible points of a ray-cast 240x320 depth image of the object
0.5 m away (real self-occlusion, points on the pixel grid) instead of the facing surface
samples (``DIST=range``: 0.35-0.8 m as the demo renders; ``CENTRE=origin``: jitter about the
object frame's origin, as the crops, instead of the points' mean).
``CROPS=crops.npz``: the object points of the rendered crops of
``learn_crops.py build`` instead (same model and loop: tells the data from the script).
``FIXED=1500``: draw the rotations from a fixed set of 1500 (a finite data set, as the
rendered crops) instead of fresh ones. Prints the mean keypoint L1 (m) of every 50 batches
(docs/accuracy.md).
"""

import os
import sys
import time

import numpy as np
import torch
import trimesh

from so3pose.data.objects import demo_objects
from so3pose.geometry.rotations import random_rotmat_torch
from so3pose.keypoints import object_keypoints
from so3pose.nn.e2i import E2ILayer
from so3pose.nn.heads import EquivariantOffsetHead
from so3pose.nn.knn import knn_indices
from so3pose.nn.vn_encoder import VNPointEncoder

torch.set_num_threads(1)
torch.manual_seed(int(os.environ.get("SEED", 0)))  # SEED: repeat a setting
view = os.environ.get("VIEW", "full")
N_POINTS = int(os.environ.get("POINTS", 512))
mesh = demo_objects()[int(sys.argv[1])]
K = torch.tensor(object_keypoints(mesh, 8)["kp"], dtype=torch.float32)
pts_np, face = trimesh.sample.sample_surface(mesh, 40000, seed=0)
pts_all = torch.tensor(np.asarray(pts_np), dtype=torch.float32)
nrm_all = torch.tensor(np.asarray(mesh.face_normals[face]), dtype=torch.float32)
enc = VNPointEncoder(k=min(16, N_POINTS), channels=(24, 48, 48), use_normals=False)
e2i = E2ILayer(enc.out_channels, 64)
head = EquivariantOffsetHead(64, enc.out_channels, 8, 128)
params = list(enc.parameters()) + list(e2i.parameters()) + list(head.parameters())
opt = torch.optim.Adam(params, lr=1e-3)
centre_ref = pts_all.mean(0)


CAM_K = np.array([[286.0, 0.0, 160.0], [0.0, 286.0, 120.0], [0.0, 0.0, 1.0]])  # demo 240x320
_v, _u = np.mgrid[0:240, 0:320]
RAYS = np.stack([(_u + 0.5 - 160.0) / 286.0, (_v + 0.5 - 120.0) / 286.0, np.ones(_u.shape)], -1)
RAYS = RAYS.reshape(-1, 3)


def raycast_view(R: np.ndarray, distance: float = 0.5) -> torch.Tensor:
    if os.environ.get("DIST") == "range":  # the demo renders' 0.35-0.8 m
        distance = float(np.random.default_rng().uniform(0.35, 0.8))
    """Visible surface points (camera frame minus the object's offset) of the mesh turned by R,
    ray cast at the demo resolution from ``distance`` metres: real self-occlusion, pixel grid."""
    posed = mesh.copy()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.0, 0.0, distance]
    posed.apply_transform(T)
    loc, _, _ = posed.ray.intersects_location(np.zeros_like(RAYS), RAYS, multiple_hits=False)
    return torch.tensor(loc - [0.0, 0.0, distance], dtype=torch.float32)


FIXED = int(os.environ.get("FIXED", 0))  # > 0: a fixed set of this many rotations, reused
FIXED_R = random_rotmat_torch(FIXED) if FIXED else None
FIXED_VIEWS: dict[int, torch.Tensor] = {}


CROPS = os.environ.get("CROPS")  # a learn_crops.py cache: train on its crops of OBJ_ID instead
if CROPS:
    _z = np.load(CROPS)
    _keep = _z["C"] == sorted(demo_objects()).index(int(sys.argv[1]))
    CROP_P = torch.from_numpy(_z["P"][_keep])  # (n, 256, 3), centred on the noisy centre
    CROP_FG = torch.from_numpy(_z["FG"][_keep]).float()
    CROP_T = torch.from_numpy(_z["T"][_keep][:, :8])  # (n, 8, 256, 3): keypoint - point


def crop_batch(B: int, N: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Object points of B rendered crops and their targets ``p - kp`` (as :func:`batch`)."""
    ix = torch.randint(0, len(CROP_P), (B,))
    sub = torch.multinomial(CROP_FG[ix] + 1e-6, N, replacement=True)
    b = torch.arange(B)[:, None]
    p = CROP_P[ix][b, sub]
    tgt = -CROP_T[ix][b[:, :, None], torch.arange(8)[None, :, None], sub[:, None]]
    return p, tgt


def batch(B: int = 8, N: int = N_POINTS) -> tuple[torch.Tensor, torch.Tensor]:
    if CROPS:
        return crop_batch(B, N)
    if FIXED_R is not None:
        pick = torch.randint(0, FIXED, (B,))
        R = FIXED_R[pick]
    else:
        R = random_rotmat_torch(B)
    clouds, targets = [], []
    for b in range(B):
        p = pts_all @ R[b].T
        if view.startswith("raycast"):
            if FIXED_R is not None:
                key = int(pick[b])
                if key not in FIXED_VIEWS:
                    FIXED_VIEWS[key] = raycast_view(R[b].double().numpy())
                p = FIXED_VIEWS[key]
            else:
                p = raycast_view(R[b].double().numpy())
        elif view != "full":
            p = p[(nrm_all @ R[b].T)[:, 2] < 0]  # facing a camera looking along +z
        p = p[torch.randint(0, len(p), (N,))]
        if "noise" in view:
            p = p + 0.002 * torch.randn_like(p)
        tgt = p[None] - (K @ R[b].T)[:, None]
        centre = centre_ref @ R[b].T
        if "jitter" in view:
            base = torch.zeros(3) if os.environ.get("CENTRE") == "origin" else p.mean(0)
            centre = base + 0.02 * torch.randn(3)  # origin: the object frame's origin
        clouds.append(p - centre)
        targets.append(tgt)
    return torch.stack(clouds), torch.stack(targets)


t0, hist = time.time(), []
for step in range(int(sys.argv[2])):
    c, tgt = batch()
    f = enc(c, None, knn_idx=knn_indices(c, enc.graph_k))
    loss = (head(e2i(f), f) - tgt).abs().sum(-1).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    hist.append(loss.item())
    if step % 50 == 49:
        mag = tgt.abs().sum(-1).mean().item()
        print(f"{step + 1} {np.mean(hist[-50:]):.4f} target {mag:.4f} {time.time() - t0:.0f}s",
              flush=True)  # fmt: skip
