"""Controlled rotation generalisation: one object's depth views, equivariant vs baseline encoder.

The full study (``study_rotation.py``) cannot show what equivariance buys at CPU budgets: neither
network learns rotations in a cluttered scene within an hour (docs/accuracy.md). This study
keeps the question and removes what makes the scene slow to learn, so that both encoders do
learn rotations and their generalisation can be compared:

- data: depth views of one demo object alone, ray-cast at the demo camera (240x320, fx 286)
  from 0.45-0.75 m, with N(0, 2 mm) point noise; ``points`` points per view, drawn with
  replacement, centred on their mean (the centre is given: the scene network predicts centres
  well, rotations are what it fails to learn);
- training views (``--train-views``, a fixed bank): the object upright, seen from 20-80 deg
  above its horizontal plane, uniform azimuth and camera roll (the ``upper`` rotations of
  ``so3pose synth``, as LineMOD's training views); test: ``--test-views`` more of those views
  (in distribution) and as many with Haar-uniform object rotations (views from everywhere);
- models, same widths: ``E`` = the VN encoder (24, 48, 48), E2I and the strictly equivariant
  offset head (:class:`so3pose.nn.heads.EquivariantOffsetHead`); ``baseline`` = the
  non-equivariant EdgeConv encoder of the same size (:class:`so3pose.nn.baseline`) and the plain
  offset head. Same steps, batch, Adam 1e-3 and L1 keypoint-offset loss (8 FPS keypoints);
- pose: each keypoint = mean over the points of (point - predicted offset), rigid fit of the
  model keypoints to them; ADD(-S) on 4000 surface samples against 0.1 x the diameter (ADD-S
  for the symmetric bottle and step block).

What it does not have: RGB (F), the SO3 loss (S; with the strict head it is zero), clutter,
segmentation, centre prediction. It is a statement about the point path only.

Usage::

    python benchmarks/study_rotation_views.py                       # objects 3,4,5,6; 400 steps
    python benchmarks/study_rotation_views.py --objects 6 --steps 50 --train-views 100 --quick
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

from so3pose.data.objects import demo_objects, demo_symmetries, mesh_diameter
from so3pose.data.render import Renderer
from so3pose.data.synth import _look_at
from so3pose.geometry.fitting import fit_rigid
from so3pose.geometry.rotations import random_rotmat
from so3pose.keypoints import object_keypoints
from so3pose.metrics import add_s
from so3pose.nn.baseline import PointEncoderBaseline
from so3pose.nn.e2i import E2ILayer
from so3pose.nn.heads import EquivariantOffsetHead, OffsetHead
from so3pose.nn.knn import knn_indices
from so3pose.nn.vn_encoder import VNPointEncoder

CAM_K = np.array([[286.0, 0.0, 160.0], [0.0, 286.0, 120.0], [0.0, 0.0, 1.0]])
N_KEYPOINTS = 8


def upper_rotation(rng: np.random.Generator, max_roll_deg: float = 180.0) -> np.ndarray:
    """(3, 3) object-to-camera rotation: object upright (z up), camera 20-80 deg above its
    horizontal plane looking at its origin, uniform azimuth, camera roll uniform in
    ``+-max_roll_deg`` (180: any roll; small: a level camera, image up = world up)."""
    elev, azim = np.radians(rng.uniform(20.0, 80.0)), rng.uniform(0.0, 2 * np.pi)
    to_cam = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
    return _look_at(to_cam, np.zeros(3), -roll)  # the synth camera; its roll turns the other way


def render_views(renderer: Renderer, obj: int, rotations: np.ndarray, rng: np.random.Generator):
    """Visible surface points (camera frame, metres) of the object at each rotation.

    Returns a list of ``(points (M, 3), R (3, 3), t (3,))``; views with < 30 points dropped."""
    views = []
    for R in rotations:
        t = np.array([0.0, 0.0, rng.uniform(0.45, 0.75)])
        hit = renderer.cast_object(obj, CAM_K, R, t)
        inside = (hit["u"] >= 0) & (hit["u"] < 320) & (hit["v"] >= 0) & (hit["v"] < 240)
        pts = hit["p_obj"][inside] @ R.T + t
        if len(pts) >= 30:
            views.append((pts, R, t))
    return views


def make_model(variant: str) -> tuple[torch.nn.Module, object]:
    """The point path of ``variant`` (``E`` or ``baseline``) and its forward function
    ``(B, N, 3) centred points -> (B, K, N, 3)`` offsets (point - keypoint, metres)."""
    widths = (24, 48, 48)
    if variant == "E":
        enc = VNPointEncoder(k=16, channels=widths, use_normals=False)
        e2i = E2ILayer(enc.out_channels, 64)
        head = EquivariantOffsetHead(64, enc.out_channels, N_KEYPOINTS, 128)

        def forward(c: torch.Tensor) -> torch.Tensor:
            f = enc(c, None, knn_idx=knn_indices(c, enc.graph_k))
            return head(e2i(f), f)

        return torch.nn.ModuleList([enc, e2i, head]), forward
    if variant == "baseline":
        benc = PointEncoderBaseline(k=16, channels=widths, use_normals=False)
        bhead = OffsetHead(3 * benc.out_channels, N_KEYPOINTS, 128)

        def forward_b(c: torch.Tensor) -> torch.Tensor:
            f = benc(c, None, knn_idx=knn_indices(c, benc.graph_k))
            return bhead(f.flatten(1, 2))

        return torch.nn.ModuleList([benc, bhead]), forward_b
    raise ValueError(f"unknown variant {variant!r}")


def sample_cloud(view, kp_obj: np.ndarray, n: int, rng: np.random.Generator):
    """Centred noisy cloud (n, 3), its offsets (K, n, 3) and the centre (3,) of one view."""
    pts, R, t = view
    p = pts[rng.integers(0, len(pts), n)] + rng.normal(0.0, 0.002, (n, 3))
    centre = p.mean(0)
    kp = kp_obj @ R.T + t
    return p - centre, p[None] - kp[:, None], centre


def evaluate(forward, model, views, kp_obj, model_pts, diameter, symmetric, n, seed) -> dict:
    """ADD(-S)-0.1d (%) and mean keypoint error (m) over ``views``."""
    model.eval()
    rng = np.random.default_rng(seed)
    ok, kp_err = [], []
    with torch.no_grad():
        for view in views:
            c, _, centre = sample_cloud(view, kp_obj, n, rng)
            off = forward(torch.tensor(c[None], dtype=torch.float32))[0].double().numpy()
            kp_est = (c[None] - off).mean(1) + centre  # (K, 3) camera frame
            R_est, t_est = fit_rigid(kp_obj, kp_est)
            _, R, t = view
            kp_err.append(np.linalg.norm(kp_est - (kp_obj @ R.T + t), axis=1).mean())
            ok.append(add_s(R_est, t_est, R, t, model_pts, symmetric) < 0.1 * diameter)
    model.train()
    return {"add_01d": 100.0 * float(np.mean(ok)), "kp_err": float(np.mean(kp_err))}


def equivariance_error(forward, model, cloud: np.ndarray) -> float:
    """max |f(R x) - R f(x)| (m) for one random rotation, eval mode."""
    model.eval()
    R = random_rotmat(1, np.random.default_rng(1))[0]
    x = torch.tensor(cloud[None], dtype=torch.float32)
    Rt = torch.tensor(R, dtype=torch.float32)
    with torch.no_grad():
        err = (forward(x @ Rt.T) - forward(x) @ Rt.T).abs().max().item()
    model.train()
    return err


def run_object(obj: int, mesh: trimesh.Trimesh, args) -> list[dict]:
    rng = np.random.default_rng(1000 + obj)
    renderer = Renderer({obj: mesh}, 240, 320)
    n_upper = args.train_views + args.test_views
    upper = np.stack([upper_rotation(rng, args.train_roll) for _ in range(n_upper)])
    t0 = time.perf_counter()
    views = render_views(renderer, obj, upper, rng)
    tests = {
        "upper": views[args.train_views :],
        "upper_any_roll": render_views(
            renderer, obj, np.stack([upper_rotation(rng) for _ in range(args.test_views)]), rng
        ),
        "uniform": render_views(renderer, obj, random_rotmat(args.test_views, rng), rng),
    }
    train = views[: args.train_views]
    print(f"obj {obj}: {len(train)} training views, test views "
          f"{ {k: len(v) for k, v in tests.items()} } rendered in "
          f"{time.perf_counter() - t0:.0f} s", flush=True)  # fmt: skip
    kp_obj = np.asarray(object_keypoints(mesh, N_KEYPOINTS)["kp"], dtype=np.float64)
    model_pts = np.asarray(trimesh.sample.sample_surface(mesh, 4000, seed=0)[0], np.float64)
    diameter = mesh_diameter(np.asarray(mesh.vertices))
    discrete, continuous = demo_symmetries(obj)
    symmetric = bool(discrete or continuous)
    rows = []
    for variant in args.variants.split(","):
        torch.manual_seed(args.seed)
        model, forward = make_model(variant)
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        brng = np.random.default_rng(args.seed)
        t0, losses = time.perf_counter(), []
        for step in range(args.steps):
            pick = brng.integers(0, len(train), args.batch)
            drawn = [sample_cloud(train[i], kp_obj, args.points, brng) for i in pick]
            c = torch.tensor(np.stack([d[0] for d in drawn]), dtype=torch.float32)
            tgt = torch.tensor(np.stack([d[1] for d in drawn]), dtype=torch.float32)
            loss = (forward(c) - tgt).abs().sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            if (step + 1) % 100 == 0:
                print(f"obj {obj} {variant}: step {step + 1} loss {np.mean(losses[-100:]):.4f}",
                      flush=True)  # fmt: skip
        train_s = time.perf_counter() - t0
        scene = (kp_obj, model_pts, diameter, symmetric, args.points, args.seed + 1)
        probe = sample_cloud(tests["upper"][0], kp_obj, args.points, np.random.default_rng(0))[0]
        row = dict(obj=obj, variant=variant, steps=args.steps, train_roll=args.train_roll,
                   ms_per_step=1000 * train_s / args.steps, loss_end=float(np.mean(losses[-50:])),
                   equivariance_error_m=equivariance_error(forward, model, probe))  # fmt: skip
        row.update({k: evaluate(forward, model, v, *scene) for k, v in tests.items()})
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def markdown_table(rows: list[dict]) -> str:
    """The study's table: ADD(-S)-0.1d per test set, share kept on uniform SO(3), errors."""
    lines = [
        "| object | variant | train roll | steps | ms/step | ADD(-S)-0.1d upper (in-dist.) "
        "| upper, any roll | uniform SO(3) | kept | keypoint error upper / uniform (mm) "
        "| equivariance error (m) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        a, b = r["upper"]["add_01d"], r["uniform"]["add_01d"]
        any_roll = r.get("upper_any_roll", {}).get("add_01d", float("nan"))
        kept = f"{100 * b / a:.0f} %" if a > 0 else "-"
        kp = f"{1000 * r['upper']['kp_err']:.1f} / {1000 * r['uniform']['kp_err']:.1f}"
        lines.append(
            f"| {r['obj']} | {r['variant']} | +-{r.get('train_roll', 180.0):g} | {r['steps']} "
            f"| {r['ms_per_step']:.0f} | {a:.1f} | {any_roll:.1f} | {b:.1f} | {kept} | {kp} "
            f"| {r['equivariance_error_m']:.1e} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--objects", default="3,4,5,6", help="demo object ids (comma-separated)")
    p.add_argument("--variants", default="baseline,E")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--points", type=int, default=256)
    p.add_argument("--train-views", type=int, default=1500)
    p.add_argument("--test-views", type=int, default=100)
    p.add_argument(
        "--train-roll",
        type=float,
        default=180.0,
        help="training camera roll range, +-deg (180: any; 15: a level camera)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="so3pose_demo/study_rotation_views.json")
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    args = p.parse_args()
    if args.quick:
        args.steps, args.train_views, args.test_views = 20, 40, 10
    torch.set_num_threads(args.threads)
    meshes = demo_objects()
    try:
        objects = [int(o) for o in args.objects.split(",")]
    except ValueError:
        raise SystemExit(f"--objects {args.objects!r}: expected comma-separated ids") from None
    unknown = sorted(set(objects) - set(meshes))
    if unknown:
        raise SystemExit(f"--objects: no demo object {unknown} (have {sorted(meshes)})")
    bad = sorted(set(args.variants.split(",")) - {"E", "baseline"})
    if bad:
        raise SystemExit(f"--variants: unknown {bad} (expected E and/or baseline)")
    rows = [r for obj in objects for r in run_object(obj, meshes[obj], args)]
    print(markdown_table(rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(rows, indent=1))
    tmp.replace(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
