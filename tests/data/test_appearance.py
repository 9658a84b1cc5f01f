"""The photo appearance: determinism, depth as the basic look, shadows and highlights checked
against analytic scenes, desk placement, the CLI option."""

import json
import zlib

import numpy as np
import pytest
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from so3pose.cli import main
from so3pose.data.appearance import (
    CameraEffects,
    Look,
    Material,
    PhotoLight,
    develop,
    kelvin_to_rgb,
    shade,
)
from so3pose.data.clutter import CLEARANCE, place_desk
from so3pose.data.objects import demo_objects
from so3pose.data.render import GroundPlane, Renderer
from so3pose.data.synth import SynthConfig, render_image, sample_scene, scaled_K

H, W = 120, 160
K = scaled_K(H, W)


def _scenes(appearance: str, idx: int = 0, seed: int = 3):
    meshes = demo_objects()
    r = Renderer(meshes, H, W)
    cfg = SynthConfig(height=H, width=W, seed=seed, appearance=appearance)
    rng = np.random.default_rng([seed, zlib.crc32(b"train"), idx])
    return r, rng, sample_scene(rng, r, sorted(meshes), [], cfg, K)


def test_photo_is_deterministic_differs_from_basic_and_keeps_the_depth():
    r, rng, scene = _scenes("photo")
    photo = render_image(r, scene, K, False, rng)
    _, rng2, again = _scenes("photo")
    assert np.array_equal(render_image(r, again, K, False, rng2)["rgb"], photo["rgb"])
    # the same scene in the basic look: same depth and masks, other colours
    basic = render_image(r, {**scene, "look": None}, K, False, rng)
    assert np.array_equal(basic["depth"], photo["depth"])
    assert all(np.array_equal(a, b) for a, b in zip(basic["visib"], photo["visib"], strict=True))
    assert np.abs(basic["rgb"].astype(int) - photo["rgb"]).mean() > 10
    # the same seed draws the same objects, poses and camera in both looks
    _, _, plain = _scenes("basic")
    for (i, R, t), (j, R2, t2) in zip(plain["gt"], scene["gt"], strict=True):
        assert i == j and np.array_equal(R, R2) and np.array_equal(t, t2)
    assert scene["plane"][0].R_cam_plane.shape == (3, 3) and len(scene["plane"]) >= 3


def test_photo_with_a_background_image_has_no_planes():
    meshes = demo_objects()
    r = Renderer(meshes, H, W)
    cfg = SynthConfig(height=H, width=W, appearance="photo", background="image")
    rng = np.random.default_rng(1)
    scene = sample_scene(rng, r, sorted(meshes), [], cfg, K)
    img = render_image(r, scene, K, False, rng)
    assert scene["plane"] == [] and np.array_equal(img["depth"] > 0, np.any(img["visib"], 0))


def test_gbuffer_leaves_depth_and_masks_unchanged():
    r, _, scene = _scenes("basic", idx=1)
    poses = scene["gt"] + scene["distractors"]
    a = r.render(K, poses, scene["background"], scene["plane"], scene["light"])
    b = r.render(K, poses, scene["background"], scene["plane"], scene["light"], gbuffer=True)
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.inst_mask, b.inst_mask)
    g = b.gbuffer
    hit = b.depth > 0
    assert np.allclose(np.linalg.norm(g.normal[hit], axis=-1), 1, atol=1e-4)
    assert np.isfinite(g.p_obj[b.inst_mask >= 0]).all() and np.isnan(g.p_obj[~hit]).all()


def _plane_facing_camera(z: float) -> GroundPlane:
    R = np.diag([1.0, -1.0, -1.0])  # normal towards the camera
    return GroundPlane(R, np.array([0.0, 0.0, z]), 2.0, np.full((4, 4, 3), 200, np.uint8), 1.0)


def _look(light: PhotoLight, n_inst: int, planes, specular=0.0, shininess=10.0) -> Look:
    mats = [Material(specular, shininess)] * n_inst
    return Look([light], np.full(3, 0.1), mats, [Material()] * len(planes), planes)


def test_box_casts_its_shadow_where_the_geometry_says():
    half = 0.05
    box = trimesh.creation.box((2 * half,) * 3)
    c = np.array([0.0, 0.0, 0.8])
    plane = _plane_facing_camera(1.0)
    l_dir = np.array([1.0, 0.0, -1.0]) / np.sqrt(2)  # towards the light: right, camera side
    r = Renderer({1: box}, H, W)
    poses = [(1, np.eye(3), c)]
    out = r.render(K, poses, plane=plane, gbuffer=True)
    light = PhotoLight(np.ones(3), direction=l_dir, softness=0.0)
    rad = shade(out, K, r, poses, _look(light, 1, [plane]))[..., 0]
    # analytic: a plane point is in shadow when its ray towards the light crosses the box
    vv, uu = np.mgrid[0:H, 0:W]
    p = np.stack([(uu + 0.5 - K[0, 2]) / K[0, 0], (vv + 0.5 - K[1, 2]) / K[1, 1]], -1)
    p = np.concatenate([p, np.ones((H, W, 1))], -1) * 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (c - half - p) / l_dir, (c + half - p) / l_dir
    t_in = np.minimum(t1, t2).max(-1)
    t_out = np.maximum(t1, t2).min(-1)
    in_shadow = (t_in < t_out) & (t_out > 0)
    on_plane = out.inst_mask == -1
    deep = ndimage.binary_erosion(in_shadow, iterations=2) & on_plane
    lit = ndimage.binary_erosion(~in_shadow, iterations=2) & on_plane
    assert deep.sum() > 100 and lit.sum() > 1000
    albedo = (200 / 255) ** 2.2
    assert np.allclose(rad[deep], albedo * 0.1, rtol=1e-3)  # ambient only
    assert np.allclose(rad[lit], albedo * (0.1 + 1 / np.sqrt(2)), rtol=1e-3)
    # a pixel at the shadow's centre is darker than its neighbour on the plane beyond it
    centre = c - l_dir * (0.2 / -l_dir[2])  # the box centre projected along the light
    u = int(K[0, 0] * centre[0] / centre[2] + K[0, 2])
    v = int(K[1, 1] * centre[1] / centre[2] + K[1, 2])
    assert in_shadow[v, u] and on_plane[v, u] and on_plane[v + 25, u]
    assert rad[v, u] < 0.2 * rad[v + 25, u]


def test_specular_highlight_lies_at_the_mirror_direction_of_a_sphere():
    radius = 0.05
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    c = np.array([0.01, -0.005, 0.5])
    l_dir = np.array([0.5, -0.6, -1.0])
    l_dir /= np.linalg.norm(l_dir)
    r = Renderer({1: sphere}, H, W)
    poses = [(1, np.eye(3), c)]
    out = r.render(K, poses, gbuffer=True)
    light = PhotoLight(np.ones(3), direction=l_dir, shadows=False)
    rad = shade(out, K, r, poses, _look(light, 1, [], specular=1.0, shininess=300.0)).sum(-1)
    # analytic: the point whose normal halves the light and the viewing direction
    n = l_dir - c / np.linalg.norm(c)
    for _ in range(10):
        n /= np.linalg.norm(n)
        p = c + radius * n
        n = l_dir - p / np.linalg.norm(p)
    uv_ref = K[:2, :2] @ (p[:2] / p[2]) + K[:2, 2] - 0.5  # pixel centre convention
    rad[out.inst_mask != 0] = -1
    v, u = np.unravel_index(np.argmax(rad), rad.shape)
    assert np.hypot(u - uv_ref[0], v - uv_ref[1]) <= 1.5
    # and the highlight is far from the diffuse maximum (normal along the light)
    p_diffuse = c + radius * l_dir
    uv_diffuse = K[:2, :2] @ (p_diffuse[:2] / p_diffuse[2]) + K[:2, 2] - 0.5
    assert np.hypot(*(uv_diffuse - uv_ref)) > 3


def test_camera_effects_keep_the_image_deterministic_and_valid():
    rad = np.random.default_rng(0).uniform(0, 0.5, (H, W, 3)).astype(np.float32)
    cam = CameraEffects(
        exposure=1.2,
        vignetting=0.3,
        defocus_px=1.0,
        motion_px=3.0,
        shot_noise=0.002,
        read_noise=0.005,
        jpeg_quality=70,
        seed=4,
    )
    a, b = develop(rad, cam), develop(rad, cam)
    assert a.dtype == np.uint8 and a.shape == (H, W, 3) and np.array_equal(a, b)
    corner, centre = a[:10, :10].mean(), a[H // 2 - 5 : H // 2 + 5, W // 2 - 5 : W // 2 + 5].mean()
    assert corner < centre  # vignetting
    warm, cold = kelvin_to_rgb(2700), kelvin_to_rgb(6500)
    assert warm[0] > warm[2] and abs(cold[0] - cold[2]) < 0.15


def test_desk_placement_touching_stacked_not_overlapping():
    rng = np.random.default_rng(5)
    halves = {k: rng.uniform(0.015, 0.06, 3) for k in range(1, 13)}
    meshes = {k: trimesh.creation.box(2 * h) for k, h in halves.items()}
    r = Renderer(meshes, 8, 8)
    keys = list(meshes)
    poses = place_desk(np.random.default_rng(4), r, keys, lambda g: np.eye(3), 0)
    pts = {k: trimesh.sample.sample_surface_even(meshes[k], 800, seed=1)[0] for k in keys}
    world = {k: pts[k] @ R.T + t for k, (R, t) in zip(keys, poses, strict=True)}
    stacked = touching = 0
    for k, (R, t) in zip(keys, poses, strict=True):
        low = (meshes[k].vertices @ R.T + t)[:, 2].min()
        assert low >= CLEARANCE - 1e-9
        stacked += low > 0.005
        for j in keys[k:]:  # the boxes after k (keys are 1, 2, ...)
            inside = np.abs((world[j] - t) @ R) < halves[k] - 1e-3  # j's points inside box k
            assert not inside.all(1).any(), (k, j)
            gap = cKDTree(world[k]).query(world[j])[0].min()
            touching += gap < 0.004
    assert stacked >= 1 and touching >= 3


def test_cli_photo_desk_and_markers(tmp_path):
    out = tmp_path / "photo"
    args = ["--images", "1", "--size", "72x96", "--quiet", "--noise"]
    assert main(["synth", "--out", str(out), *args, "--appearance", "photo",
                 "--placement", "desk"]) == 0  # fmt: skip
    marker = json.loads((out / "train" / ".synth_config.json").read_text())
    assert marker["appearance"] == "photo" and marker["placement"] == "desk"
    assert (out / "train" / "000000" / "rgb" / "000000.png").is_file()


@pytest.mark.parametrize("surface", ["table", "wall", "floor"])
def test_plane_textures_are_varied_images(surface):
    from so3pose.data.textures import plane_texture

    a = plane_texture(np.random.default_rng(1), surface, 128)
    b = plane_texture(np.random.default_rng(2), surface, 128)
    assert a.shape == (128, 128, 3) and a.dtype == np.uint8 and not np.array_equal(a, b)
    assert a.std() > 1.0  # not one flat colour
