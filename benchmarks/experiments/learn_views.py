"""What makes rotations hard to learn: partial views, noise, an unknown centre, few points?

Usage::

    python benchmarks/experiments/learn_views.py OBJ_ID STEPS [--view half] [--points 512]
    # as run: 6 300 (the mallet), one thread; --help lists the options

Like ``learn_one_object.py`` (VN encoder (24, 48, 48) + strict head, batch 8, Adam 1e-3), with
the sampled surface points restricted to those facing the camera after the random rotation
(``--view half``: normal . z < 0, self-occlusion ignored), plus N(0, 2 mm) point noise
(``_noise``), plus the cloud centred on its own mean with N(0, 2 cm) jitter instead of the
object's surface mean (``_jitter``); ``raycast``: the visible points of a ray-cast 240x320 depth
image of the object 0.5 m away (real self-occlusion, points on the pixel grid) instead of the
facing surface samples (``--dist range``: 0.35-0.8 m as the demo renders; ``--centre origin``:
jitter about the object frame's origin, as the crops, instead of the points' mean).
``--crops crops.npz``: the object points of the rendered crops of ``learn_crops.py build``
instead (same model and loop: tells the data from the script). ``--fixed 1500``: draw the
rotations from a fixed set of 1500 (a finite data set, as the rendered crops) instead of fresh
ones. Prints the mean keypoint L1 (m) of every 50 batches (docs/experiments.md).
"""

import argparse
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

VIEWS = ("full", "half", "half_noise", "half_jitter", "half_noise_jitter", "raycast",
         "raycast_noise", "raycast_jitter", "raycast_noise_jitter")  # fmt: skip
CAM_K = np.array([[286.0, 0.0, 160.0], [0.0, 286.0, 120.0], [0.0, 0.0, 1.0]])  # demo 240x320
_v, _u = np.mgrid[0:240, 0:320]
RAYS = np.stack([(_u + 0.5 - 160.0) / 286.0, (_v + 0.5 - 120.0) / 286.0, np.ones(_u.shape)], -1)
RAYS = RAYS.reshape(-1, 3)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("obj_id", type=int, help="demo object id (6: the mallet)")
    p.add_argument("steps", type=int, help="training steps (batches of 8)")
    p.add_argument("--view", choices=VIEWS, default="full", metavar="VIEW",
                   help=f"training clouds: {', '.join(VIEWS)} (full)")  # fmt: skip
    p.add_argument("--points", type=int, default=512, metavar="N", help="points per cloud (512)")
    p.add_argument("--seed", type=int, default=0, help="torch seed, to repeat a setting (0)")
    p.add_argument("--dist", choices=("fixed", "range"), default="fixed",
                   help="raycast views: 0.5 m away (fixed) or 0.35-0.8 m (range)")  # fmt: skip
    p.add_argument("--centre", choices=("mean", "origin"), default="mean",
                   help="_jitter views: about the points' mean or the object's origin")  # fmt: skip
    p.add_argument("--fixed", type=int, default=0, metavar="N",
                   help="> 0: a fixed set of N rotations, reused (0: fresh ones)")  # fmt: skip
    p.add_argument("--crops", default=None, metavar="FILE",
                   help="a learn_crops.py cache: train on its crops of OBJ_ID instead")  # fmt: skip
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    view, n_points = args.view, args.points
    mesh = demo_objects()[args.obj_id]
    K = torch.tensor(object_keypoints(mesh, 8)["kp"], dtype=torch.float32)
    pts_np, face = trimesh.sample.sample_surface(mesh, 40000, seed=0)
    pts_all = torch.tensor(np.asarray(pts_np), dtype=torch.float32)
    nrm_all = torch.tensor(np.asarray(mesh.face_normals[face]), dtype=torch.float32)
    enc = VNPointEncoder(k=min(16, n_points), channels=(24, 48, 48), use_normals=False)
    e2i = E2ILayer(enc.out_channels, 64)
    head = EquivariantOffsetHead(64, enc.out_channels, 8, 128)
    params = list(enc.parameters()) + list(e2i.parameters()) + list(head.parameters())
    opt = torch.optim.Adam(params, lr=1e-3)
    centre_ref = pts_all.mean(0)

    def raycast_view(R: np.ndarray, distance: float = 0.5) -> torch.Tensor:
        """Visible surface points (camera frame minus the object's offset) of the mesh turned
        by R, ray cast at the demo resolution from ``distance`` metres: real self-occlusion,
        pixel grid."""
        if args.dist == "range":  # the demo renders' 0.35-0.8 m
            distance = float(np.random.default_rng().uniform(0.35, 0.8))
        posed = mesh.copy()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [0.0, 0.0, distance]
        posed.apply_transform(T)
        loc, _, _ = posed.ray.intersects_location(np.zeros_like(RAYS), RAYS, multiple_hits=False)
        return torch.tensor(loc - [0.0, 0.0, distance], dtype=torch.float32)

    fixed_R = random_rotmat_torch(args.fixed) if args.fixed else None
    fixed_views: dict[int, torch.Tensor] = {}
    if args.crops:
        z = np.load(args.crops)
        keep = z["C"] == sorted(demo_objects()).index(args.obj_id)
        crop_p = torch.from_numpy(z["P"][keep])  # (n, 256, 3), centred on the noisy centre
        crop_fg = torch.from_numpy(z["FG"][keep]).float()
        crop_t = torch.from_numpy(z["T"][keep][:, :8])  # (n, 8, 256, 3): keypoint - point

    def crop_batch(B: int, N: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Object points of B rendered crops and their targets ``p - kp`` (as ``batch``)."""
        ix = torch.randint(0, len(crop_p), (B,))
        sub = torch.multinomial(crop_fg[ix] + 1e-6, N, replacement=True)
        b = torch.arange(B)[:, None]
        p = crop_p[ix][b, sub]
        tgt = -crop_t[ix][b[:, :, None], torch.arange(8)[None, :, None], sub[:, None]]
        return p, tgt

    def batch(B: int = 8, N: int = n_points) -> tuple[torch.Tensor, torch.Tensor]:
        if args.crops:
            return crop_batch(B, N)
        if fixed_R is not None:
            pick = torch.randint(0, args.fixed, (B,))
            R = fixed_R[pick]
        else:
            R = random_rotmat_torch(B)
        clouds, targets = [], []
        for b in range(B):
            p = pts_all @ R[b].T
            if view.startswith("raycast"):
                if fixed_R is not None:
                    key = int(pick[b])
                    if key not in fixed_views:
                        fixed_views[key] = raycast_view(R[b].double().numpy())
                    p = fixed_views[key]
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
                base = torch.zeros(3) if args.centre == "origin" else p.mean(0)
                centre = base + 0.02 * torch.randn(3)  # origin: the object frame's origin
            clouds.append(p - centre)
            targets.append(tgt)
        return torch.stack(clouds), torch.stack(targets)

    t0, hist = time.time(), []
    for step in range(args.steps):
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


if __name__ == "__main__":
    main()
