"""Rendering speed of the CPU ray-casting renderer at 640x480 with 5 demo objects.

Prints medians over several frames of random synth scenes (ground plane + background):
- ``render``: ``Renderer.render`` alone (objects cast inside their projected boxes, plane
  analytic); the issue's bar is >= 5 frames per second on the 2-core machine;
- ``synth image``: drawing the scene + render + sensor noise + writing rgb/depth/mask PNGs
  (what ``so3pose synth`` does per image);
- reference, same run: the same objects cast over every pixel of the image (no boxes).

With ``--photo``, the same scenes (same seeds: the same objects, poses and camera) also in
the photo appearance, timed in the same run: ``render`` is then the G-buffer render + shading
with shadows + the camera's effects (``so3pose.data.appearance``), ``synth image`` adds the
scene's drawing (room textures, lights) and the PNGs; the ratios photo / basic are printed,
and the share of the shadow rays (the photo shading timed again without them).
``--distractors DIR --distractors-per-image A-B --placement desk`` adds clutter as synth does.

Usage: ``python benchmarks/bench_render.py [--frames 10] [--size 480x640] [--photo]``
"""

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from so3pose.data import bop
from so3pose.data.appearance import develop, shade
from so3pose.data.objects import demo_objects
from so3pose.data.render import Renderer
from so3pose.data.synth import (
    SynthConfig,
    _write_image,
    mesh_from_model,
    render_image,
    sample_scene,
    scaled_K,
)


def _full_image_cast(r: Renderer, K, poses) -> None:
    """Reference: cast every pixel against every object (what the box restriction avoids)."""
    H, W = r.height, r.width
    vv, uu = np.mgrid[0:H, 0:W]
    dirs = np.stack(
        [(uu + 0.5 - K[0, 2]) / K[0, 0], (vv + 0.5 - K[1, 2]) / K[1, 1], np.ones((H, W))], -1
    ).reshape(-1, 3)
    for key, R, t in poses:
        md = r._mesh_data(key)
        d_obj = dirs @ R
        md.intersector.intersects_first(np.broadcast_to(-R.T @ t, d_obj.shape), d_obj)


def _shadow_time(r: Renderer, K, out, poses, look) -> float:
    """Seconds the shadow rays add to ``shade`` (timed again without them)."""
    t0 = time.perf_counter()
    shade(out, K, r, poses, look)
    t1 = time.perf_counter()
    lights = [dataclasses.replace(light, shadows=False) for light in look.lights]
    shade(out, K, r, poses, dataclasses.replace(look, lights=lights))
    return (t1 - t0) - (time.perf_counter() - t1)


def _time_look(r: Renderer, K, cfg: SynthConfig, ids, d_ids, frames: int, sdir: Path):
    """Median seconds of (render, synth image, shadows) over the scenes of seeds 0..frames-1."""
    t_render, t_synth, t_shadow = [], [], []
    for i in range(frames):
        t0 = time.perf_counter()
        s = sample_scene(np.random.default_rng(i), r, ids, d_ids, cfg, K)
        t1 = time.perf_counter()
        poses = s["gt"] + s["distractors"]
        look = s.get("look")
        out = r.render(K, poses, s["background"], s["plane"], s["light"], gbuffer=bool(look))
        if look is not None:
            develop(shade(out, K, r, poses, look), look.camera)
        t2 = time.perf_counter()
        img = render_image(r, s, K, True, np.random.default_rng(i))
        _write_image(sdir, i, img)
        t3 = time.perf_counter()
        t_render.append(t2 - t1)
        t_synth.append((t1 - t0) + (t3 - t2))
        t_shadow.append(0.0 if look is None else _shadow_time(r, K, out, poses, look))
    return float(np.median(t_render)), float(np.median(t_synth)), float(np.median(t_shadow))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--size", default="480x640")
    p.add_argument("--photo", action="store_true", help="also time the photo appearance")
    p.add_argument("--distractors", default=None, metavar="DIR", help="BOP models folder")
    p.add_argument("--distractors-per-image", default="0-3", metavar="A-B")
    p.add_argument("--placement", default="cluster", choices=("cluster", "desk"))
    args = p.parse_args()
    h, w = (int(x) for x in args.size.split("x"))
    meshes = dict(demo_objects())
    d_ids: list[int] = []
    if args.distractors:
        ddir = Path(args.distractors)
        for k, i in enumerate(sorted(bop.load_models_info(ddir / "models_info.json"))):
            rgb = np.random.default_rng([0, i]).integers(30, 230, 3)
            meshes[-(k + 1)] = mesh_from_model(bop.load_model(ddir, i), rgb)
            d_ids.append(-(k + 1))
    ids = [i for i in sorted(meshes) if i > 0]
    r = Renderer(meshes, h, w)
    K = scaled_K(h, w)
    lo, hi = (int(x) for x in args.distractors_per_image.split("-"))
    cfg = SynthConfig(
        height=h,
        width=w,
        objects_per_image=(5, 5),
        n_distractors=(lo, hi),
        placement=args.placement,
    )
    for key in meshes:  # build the BVHs once (as a long synth run does)
        r._mesh_data(key).intersector.intersects_first(np.zeros((1, 3)), np.ones((1, 3)))
    looks = [("basic", cfg)]
    if args.photo:
        looks.append(("photo", dataclasses.replace(cfg, appearance="photo")))
    med = {}
    with tempfile.TemporaryDirectory() as tmp:
        sdir = Path(tmp)
        for d in ("rgb", "depth", "mask", "mask_visib"):
            (sdir / d).mkdir()
        for name, c in looks:
            med[name] = _time_look(r, K, c, ids, d_ids, args.frames, sdir)
        t_ref = []
        for i in range(args.frames):
            s = sample_scene(np.random.default_rng(i), r, ids, d_ids, cfg, K)
            t0 = time.perf_counter()
            _full_image_cast(r, K, s["gt"] + s["distractors"])
            t_ref.append(time.perf_counter() - t0)
    clutter = f" + {args.distractors_per_image} distractors ({args.placement})" if d_ids else ""
    print(f"{w}x{h}, 5 demo objects{clutter} + planes, median over {args.frames} frames")
    for name, (t_r, t_s, _) in med.items():
        print(f"{name:5s} render:                  {t_r * 1e3:7.1f} ms  = {1 / t_r:5.1f} fps")
        print(f"{name:5s} synth image (+noise+png) {t_s * 1e3:7.1f} ms  = {1 / t_s:5.1f} fps")
    if "photo" in med:
        (br, bs, _), (pr, ps, psh) = med["basic"], med["photo"]
        print(f"photo render, of which shadow rays: {psh * 1e3:7.1f} ms (x{psh / br:.2f} basic)")
        print(f"photo / basic: render x{pr / br:.2f}, synth image x{ps / bs:.2f}")
    t = float(np.median(t_ref))
    print(
        f"reference full-image ray cast (objects only): {t * 1e3:7.1f} ms"
        f"  -> box restriction speed-up x{t / med['basic'][0]:.1f}"
    )


if __name__ == "__main__":
    main()
