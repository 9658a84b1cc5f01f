"""Controlled rotation generalisation: one object's depth views, equivariant vs baseline encoder.

The full study (``study_rotation.py``) cannot show what equivariance buys at CPU budgets: neither
network learns rotations in a cluttered scene within an hour (docs/experiments.md). This study
keeps the question and removes what makes the scene slow to learn, so that both encoders do
learn rotations and their generalisation can be compared:

- data: depth views of one demo object alone, ray-cast at the demo camera (240x320, fx 286)
  from 0.45-0.75 m, with N(0, 2 mm) point noise; ``points`` points per view, drawn with
  replacement, centred on their mean (the centre is given: the scene network predicts centres
  well, rotations are what it fails to learn);
- training views (``--train-views``, a fixed bank): the object upright, seen from
  ``--train-elev`` degrees above its horizontal plane (default 0-90: the whole upper view
  hemisphere, as LineMOD's training views; 20-80 is the camera range of the scene renders of
  ``so3pose synth --rotations upper``), uniform azimuth and camera roll; test:
  ``--test-views`` more of those views (in distribution) and as many with Haar-uniform object
  rotations (views from everywhere);
- models, same widths: ``E`` = the VN encoder (24, 48, 48), E2I and the strictly equivariant
  offset head (:class:`so3pose.nn.heads.EquivariantOffsetHead`); ``baseline`` = the
  non-equivariant EdgeConv encoder of the same size (:class:`so3pose.nn.baseline`) and the plain
  offset head. ``+F`` (``E+F``, ``baseline+F``): each point's colour (the mesh's face colour,
  shaded by the ray's angle, with gain and noise jitter) through two point-wise layers,
  concatenated with the invariant features before the head: the paper's fusion of RGB
  features, here with per-point colour standing in for the CNN's. Same steps, batch, Adam 1e-3
  and L1 keypoint-offset loss (8 FPS keypoints);
- pose: each keypoint = mean over the points of (point - predicted offset), rigid fit of the
  model keypoints to them; ADD(-S) on 4000 surface samples against 0.1 x the diameter (ADD-S
  for the symmetric bottle and step block).

What it does not have: an RGB image and CNN (``+F`` uses per-point colour), the SO3 loss (S; with
the strict head it is identically zero), clutter, segmentation, centre prediction.

Usage::

    python benchmarks/study_rotation_views.py                       # objects 3,4,5,6; 400 steps
    python benchmarks/study_rotation_views.py --variants E,E+F --steps 600 --train-roll 15
    python benchmarks/study_rotation_views.py --objects 6 --steps 50 --train-views 100 --quick
"""

import argparse
import json
import time
from collections.abc import Callable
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


def upper_rotation(
    rng: np.random.Generator, max_roll_deg: float = 180.0, elev_deg: tuple = (0.0, 90.0)
) -> np.ndarray:
    """(3, 3) object-to-camera rotation: object upright (z up), camera ``elev_deg`` (lo, hi)
    above its horizontal plane looking at its origin, directions uniform on that band of the
    sphere (uniform sine of the elevation; uniform azimuth), camera roll uniform in
    ``+-max_roll_deg`` (180: any roll; small: a level camera, image up = world up)."""
    lo, hi = np.sin(np.radians(elev_deg[0])), np.sin(np.radians(elev_deg[1]))
    elev, azim = np.arcsin(rng.uniform(lo, hi)), rng.uniform(0.0, 2 * np.pi)
    to_cam = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
    return _look_at(to_cam, np.zeros(3), -roll)  # the synth camera; its roll turns the other way


def render_views(
    renderer: Renderer,
    obj: int,
    rotations: np.ndarray,
    rng: np.random.Generator,
    face_rgb: np.ndarray,
):
    """Visible surface points (camera frame, metres) of the object at each rotation.

    ``face_rgb`` (F, 3) in [0, 1]: the mesh's colour per face. Each point's colour is its
    face's, shaded by the cosine between the face normal and the ray (0.35 ambient).

    Returns a list of ``(points (M, 3), R (3, 3), t (3,), rgb (M, 3))``; views with < 30
    points dropped."""
    mesh = renderer.meshes[obj]
    views = []
    for R in rotations:
        t = np.array([0.0, 0.0, rng.uniform(0.45, 0.75)])
        hit = renderer.cast_object(obj, CAM_K, R, t)
        inside = (hit["u"] >= 0) & (hit["u"] < 320) & (hit["v"] >= 0) & (hit["v"] < 240)
        p_obj, tri = hit["p_obj"][inside], hit["tri"][inside]
        pts = p_obj @ R.T + t
        if len(pts) >= 30:
            ray = -R.T @ t - p_obj  # towards the camera, object frame
            ray /= np.linalg.norm(ray, axis=1, keepdims=True)
            cos = np.abs(np.einsum("ij,ij->i", mesh.face_normals[tri], ray))
            views.append((pts, R, t, face_rgb[tri] * (0.35 + 0.65 * cos[:, None])))
    return views


VARIANTS = ("baseline", "baseline+F", "E", "E+F")


def make_model(variant: str) -> tuple[torch.nn.Module, Callable]:
    """The point path of ``variant`` and its forward function
    ``((B, N, 3) centred points, (B, N, 3) colours) -> (B, K, N, 3)`` offsets (point - keypoint,
    metres). ``E``: VN encoder, E2I and the strict equivariant head; ``baseline``: EdgeConv
    encoder and the plain head; ``+F``: per-point colour features (two point-wise layers, 16
    channels) concatenated with the invariant (E) or all (baseline) features before the head,
    as the paper's fusion of RGB features (the colours are rotation-invariant, so ``E+F`` stays
    exactly equivariant; the SO3 loss S is identically zero for the strict head)."""
    widths, c_rgb = (24, 48, 48), 16
    base, fused = variant.removesuffix("+F"), variant.endswith("+F")
    rgb_net = torch.nn.Sequential(
        torch.nn.Conv1d(3, c_rgb, 1), torch.nn.ReLU(), torch.nn.Conv1d(c_rgb, c_rgb, 1)
    )

    def with_rgb(scalars: torch.Tensor, rgb: torch.Tensor) -> torch.Tensor:
        return torch.cat([scalars, rgb_net(rgb.transpose(1, 2))], 1) if fused else scalars

    extra = c_rgb if fused else 0
    if base == "E":
        enc = VNPointEncoder(k=16, channels=widths, use_normals=False)
        e2i = E2ILayer(enc.out_channels, 64)
        head = EquivariantOffsetHead(64 + extra, enc.out_channels, N_KEYPOINTS, 128)

        def forward(c: torch.Tensor, rgb: torch.Tensor) -> torch.Tensor:
            f = enc(c, None, knn_idx=knn_indices(c, enc.graph_k))
            return head(with_rgb(e2i(f), rgb), f)

        return torch.nn.ModuleList([enc, e2i, head, rgb_net]), forward
    if base == "baseline":
        benc = PointEncoderBaseline(k=16, channels=widths, use_normals=False)
        bhead = OffsetHead(3 * benc.out_channels + extra, N_KEYPOINTS, 128)

        def forward_b(c: torch.Tensor, rgb: torch.Tensor) -> torch.Tensor:
            f = benc(c, None, knn_idx=knn_indices(c, benc.graph_k))
            return bhead(with_rgb(f.flatten(1, 2), rgb))

        return torch.nn.ModuleList([benc, bhead, rgb_net]), forward_b
    raise ValueError(f"unknown variant {variant!r}")


def sample_cloud(view, kp_obj: np.ndarray, n: int, rng: np.random.Generator):
    """One view's centred noisy cloud (n, 3), offsets (K, n, 3), centre (3,) and colours (n, 3).

    Colours get a random gain per cloud (0.75-1.25, times 0.9-1.1 per channel) and N(0, 0.02)
    per point, clipped to [0, 1]."""
    pts, R, t, rgb = view
    pick = rng.integers(0, len(pts), n)
    p = pts[pick] + rng.normal(0.0, 0.002, (n, 3))
    gain = rng.uniform(0.75, 1.25) * rng.uniform(0.9, 1.1, 3)
    colour = np.clip(rgb[pick] * gain + rng.normal(0.0, 0.02, (n, 3)), 0.0, 1.0)
    centre = p.mean(0)
    kp = kp_obj @ R.T + t
    return p - centre, p[None] - kp[:, None], centre, colour


def _tensor(a) -> torch.Tensor:
    return torch.tensor(np.asarray(a), dtype=torch.float32)


def evaluate(forward, model, views, kp_obj, model_pts, diameter, symmetric, n, seed) -> dict:
    """ADD(-S)-0.1d (%) and mean keypoint error (m) over ``views``."""
    model.eval()
    rng = np.random.default_rng(seed)
    ok, kp_err = [], []
    with torch.no_grad():
        for view in views:
            c, _, centre, rgb = sample_cloud(view, kp_obj, n, rng)
            off = forward(_tensor(c[None]), _tensor(rgb[None]))[0].double().numpy()
            kp_est = (c[None] - off).mean(1) + centre  # (K, 3) camera frame
            R_est, t_est = fit_rigid(kp_obj, kp_est)
            _, R, t, _ = view
            kp_err.append(np.linalg.norm(kp_est - (kp_obj @ R.T + t), axis=1).mean())
            ok.append(add_s(R_est, t_est, R, t, model_pts, symmetric) < 0.1 * diameter)
    model.train()
    return {"add_01d": 100.0 * float(np.mean(ok)), "kp_err": float(np.mean(kp_err))}


def equivariance_error(forward, model, cloud: np.ndarray, rgb: np.ndarray) -> float:
    """max |f(R x, c) - R f(x, c)| (m) for one random rotation, eval mode."""
    model.eval()
    R = random_rotmat(1, np.random.default_rng(1))[0]
    x, c, Rt = _tensor(cloud[None]), _tensor(rgb[None]), _tensor(R)
    with torch.no_grad():
        err = (forward(x @ Rt.T, c) - forward(x, c) @ Rt.T).abs().max().item()
    model.train()
    return err


def run_object(obj: int, mesh: trimesh.Trimesh, args) -> list[dict]:
    rng = np.random.default_rng(1000 + obj)
    renderer = Renderer({obj: mesh}, 240, 320)
    vertex_rgb = np.asarray(mesh.visual.vertex_colors, np.float64)[:, :3] / 255.0
    face_rgb = vertex_rgb[mesh.faces].mean(1)
    n_upper = args.train_views + args.test_views
    upper = np.stack([upper_rotation(rng, args.train_roll, args.elev) for _ in range(n_upper)])
    t0 = time.perf_counter()
    views = render_views(renderer, obj, upper, rng, face_rgb)
    tests = {
        "upper": views[args.train_views :],
        "upper_any_roll": render_views(
            renderer,
            obj,
            np.stack([upper_rotation(rng, elev_deg=args.elev) for _ in range(args.test_views)]),
            rng,
            face_rgb,
        ),
        "uniform": render_views(renderer, obj, random_rotmat(args.test_views, rng), rng, face_rgb),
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
            c, tgt, rgb = (_tensor(np.stack([d[i] for d in drawn])) for i in (0, 1, 3))
            loss = (forward(c, rgb) - tgt).abs().sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            if (step + 1) % 100 == 0:
                print(f"obj {obj} {variant}: step {step + 1} loss {np.mean(losses[-100:]):.4f}",
                      flush=True)  # fmt: skip
        train_s = time.perf_counter() - t0
        scene = (kp_obj, model_pts, diameter, symmetric, args.points, args.seed + 1)
        probe = sample_cloud(tests["upper"][0], kp_obj, args.points, np.random.default_rng(0))
        eq_err = equivariance_error(forward, model, probe[0], probe[3])
        row = dict(obj=obj, variant=variant, steps=args.steps, train_roll=args.train_roll,
                   train_elev=list(args.elev),
                   ms_per_step=1000 * train_s / args.steps, loss_end=float(np.mean(losses[-50:])),
                   equivariance_error_m=eq_err)  # fmt: skip
        row.update({k: evaluate(forward, model, v, *scene) for k, v in tests.items()})
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def markdown_table(rows: list[dict]) -> str:
    """The study's table: ADD(-S)-0.1d per test set, share kept on uniform SO(3), errors."""
    lines = [
        "| object | variant | train elev | train roll | steps | ms/step "
        "| ADD(-S)-0.1d upper (in-dist.) "
        "| upper, any roll | uniform SO(3) | kept | keypoint error upper / uniform (mm) "
        "| equivariance error (m) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        a, b = r["upper"]["add_01d"], r["uniform"]["add_01d"]
        any_roll = r.get("upper_any_roll", {}).get("add_01d", float("nan"))
        kept = f"{100 * b / a:.0f} %" if a > 0 else "-"
        kp = f"{1000 * r['upper']['kp_err']:.1f} / {1000 * r['uniform']['kp_err']:.1f}"
        lo, hi = r.get("train_elev", (20.0, 80.0))  # rows of before the option: 20-80 deg
        lines.append(
            f"| {r['obj']} | {r['variant']} | {lo:g}-{hi:g} | +-{r.get('train_roll', 180.0):g} "
            f"| {r['steps']} "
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
    p.add_argument(
        "--train-elev",
        default="0,90",
        help="camera elevation band of the training (and in-distribution test) views, "
        "'LO,HI' deg above the object's horizontal plane",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="so3pose_demo/study_rotation_views.json")
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    args = p.parse_args()
    if args.quick:
        args.steps, args.train_views, args.test_views = 20, 40, 10
    try:
        args.elev = tuple(float(v) for v in args.train_elev.split(","))
    except ValueError:
        args.elev = ()
    if len(args.elev) != 2 or not -90.0 <= args.elev[0] < args.elev[1] <= 90.0:
        raise SystemExit(
            f"--train-elev {args.train_elev!r}: expected 'LO,HI' with -90 <= LO < HI <= 90"
        )
    torch.set_num_threads(args.threads)
    meshes = demo_objects()
    try:
        objects = [int(o) for o in args.objects.split(",")]
    except ValueError:
        raise SystemExit(f"--objects {args.objects!r}: expected comma-separated ids") from None
    unknown = sorted(set(objects) - set(meshes))
    if unknown:
        raise SystemExit(f"--objects: no demo object {unknown} (have {sorted(meshes)})")
    bad = sorted(set(args.variants.split(",")) - set(VARIANTS))
    if bad:
        raise SystemExit(f"--variants: unknown {bad} (expected some of {', '.join(VARIANTS)})")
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
