"""``so3pose synth``: complete BOP output that the BOP readers read back exactly; determinism."""

import json
import zlib
from pathlib import Path

import numpy as np
import pytest

from so3pose.cli import main
from so3pose.data import bop
from so3pose.data.bop_images import BopSplit, read_depth, read_mask
from so3pose.data.objects import demo_objects
from so3pose.data.render import Renderer
from so3pose.data.synth import DEPTH_SCALE, SynthConfig, render_image, sample_scene, scaled_K

ARGS = ["--images", "3", "--size", "120x160", "--seed", "7", "--quiet"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "ds"
    assert main(["synth", "--out", str(out), "--split", "test", *ARGS]) == 0
    return out


def _replay(seed=7, split="test", n=3, h=120, w=160):
    """Scenes and renders recomputed independently of the files (same seeding as synth)."""
    cfg = SynthConfig(split=split, n_images=n, height=h, width=w, seed=seed)
    meshes = demo_objects()
    r = Renderer(meshes, h, w)
    K = scaled_K(h, w)
    res = []
    for idx in range(n):
        rng = np.random.default_rng([seed, zlib.crc32(split.encode()), idx])
        scene = sample_scene(rng, r, sorted(meshes), [], cfg, K)
        res.append((scene, render_image(r, scene, K, False, rng)))
    return K, res


def test_layout(dataset):
    for p in (
        "camera.json",
        "models/models_info.json",
        "models/obj_000001.ply",
        "test_targets_bop19.json",
        "test/000000/scene_gt.json",
        "test/000000/scene_camera.json",
        "test/000000/scene_gt_info.json",
        "test/000000/rgb/000002.png",
        "test/000000/depth/000000.png",
        "test/000000/mask_visib/000000_000000.png",
        "test/000000/mask/000000_000000.png",
    ):
        assert (dataset / p).is_file(), p
    cam = bop.load_json(dataset / "camera.json")
    assert (cam["width"], cam["height"], cam["depth_scale"]) == (160, 120, DEPTH_SCALE)


def test_read_back_poses_K_masks_exactly(dataset):
    K, replay = _replay()
    sdir = dataset / "test" / "000000"
    gts = bop.load_scene_gt(sdir / "scene_gt.json")
    cams = bop.load_scene_camera(sdir / "scene_camera.json")
    infos = bop.load_scene_gt_info(sdir / "scene_gt_info.json")
    assert sorted(gts) == [0, 1, 2]
    for im_id, (scene, img) in enumerate(replay):
        assert np.allclose(cams[im_id].K, K, atol=1e-12, rtol=0)
        assert cams[im_id].depth_scale == DEPTH_SCALE
        assert len(gts[im_id]) == len(scene["gt"])
        for k, (gt, (obj_id, R, t)) in enumerate(zip(gts[im_id], scene["gt"], strict=True)):
            assert gt.obj_id == obj_id
            assert np.abs(gt.R - R).max() < 1e-12 and np.abs(gt.t - t).max() < 1e-12
            mv = read_mask(sdir / "mask_visib" / f"{im_id:06d}_{k:06d}.png")
            assert np.array_equal(mv, img["visib"][k])
            assert np.array_equal(
                read_mask(sdir / "mask" / f"{im_id:06d}_{k:06d}.png"), img["full"][k]
            )
            assert infos[im_id][k]["px_count_visib"] == mv.sum()
            assert infos[im_id][k]["visib_fract"] == pytest.approx(img["info"][k]["visib_fract"])
        depth = read_depth(sdir / "depth" / f"{im_id:06d}.png", DEPTH_SCALE)
        assert np.abs(depth - img["depth"]).max() <= 0.5e-4 + 1e-7  # 0.1 mm png units
    split = BopSplit(dataset, "test")  # the project's image reader sees the same
    frame = split[0]
    assert frame.rgb.shape == (120, 160, 3) and np.allclose(frame.K, K)


def test_targets_follow_bop_visibility_rule(dataset):
    targets = bop.load_targets(dataset / "test_targets_bop19.json")
    gts = bop.load_scene_gt(dataset / "test" / "000000" / "scene_gt.json")
    infos = bop.load_scene_gt_info(dataset / "test" / "000000" / "scene_gt_info.json")
    expected = {}
    for im_id in gts:
        for gt, info in zip(gts[im_id], infos[im_id], strict=True):
            if info["visib_fract"] >= 0.1:
                expected[(im_id, gt.obj_id)] = expected.get((im_id, gt.obj_id), 0) + 1
    assert {(t.im_id, t.obj_id): t.inst_count for t in targets} == expected


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_same_seed_same_files_and_resume(dataset, tmp_path):
    out = tmp_path / "again"
    assert main(["synth", "--out", str(out), "--split", "test", *ARGS]) == 0
    ref = _files(dataset)
    assert _files(out) == ref
    (out / "test" / "000000" / "rgb" / "000001.png").unlink()  # interrupted image
    (out / "test" / "000000" / "scene_gt.json").unlink()
    assert main(["synth", "--out", str(out), "--split", "test", *ARGS]) == 0
    assert _files(out) == ref
    other = tmp_path / "other"
    assert main(["synth", "--out", str(other), "--split", "test", *ARGS[:-2], "8", "--quiet"]) == 0
    assert _files(other)["test/000000/scene_gt.json"] != ref["test/000000/scene_gt.json"]


def test_noise_and_upper_rotations(tmp_path):
    out = tmp_path / "noisy"
    args = ["--images", "1", "--size", "96x128", "--noise", "--rotations", "upper", "--quiet"]
    assert main(["synth", "--out", str(out), *args]) == 0
    info = bop.load_scene_gt_info(out / "train" / "000000" / "scene_gt_info.json")[0]
    assert all(i["px_count_valid"] <= i["px_count_all"] for i in info)
    assert not (out / "test_targets_bop19.json").exists()  # train split: no targets
    # upper: the camera sees every object from its upper hemisphere (object z towards camera)
    cfg = SynthConfig(rotations="upper", height=96, width=128)
    meshes = demo_objects()
    r = Renderer(meshes, 96, 128)
    ups = []
    for s in range(20):
        scene = sample_scene(
            np.random.default_rng(s), r, sorted(meshes), [], cfg, scaled_K(96, 128)
        )
        ups += [float(R[:, 2] @ -t) > 0 for _, R, t in scene["gt"]]
    assert all(ups)


@pytest.mark.parametrize("elevation", [(20.0, 25.0), (75.0, 80.0)])
def test_camera_elevation_is_drawn_in_its_range(elevation):
    """The camera's optical axis (row 2 of the table plane's world-to-camera rotation) dips
    below the horizon by the drawn elevation (it aims at the objects, +-2 cm: +-2 deg)."""
    cfg = SynthConfig(height=96, width=128, elevation=elevation)
    meshes = demo_objects()
    r = Renderer(meshes, 96, 128)
    dips = []
    for s in range(10):
        scene = sample_scene(np.random.default_rng(s), r, sorted(meshes), [], cfg,
                             scaled_K(96, 128))  # fmt: skip
        dips.append(np.degrees(np.arcsin(-scene["plane"].R_cam_plane[2, 2])))
    assert elevation[0] - 2 < min(dips) and max(dips) < elevation[1] + 2, dips


@pytest.mark.parametrize(
    "args, message",
    [
        (["--elevation", "0-40"], "--elevation 0-40: need 0 < A <= B <= 90"),
        (["--elevation", "50-40"], "--elevation 50-40"),
        (["--elevation", "20"], "--elevation"),
        (["--obj-ids", "1,42"], "42"),
        (["--size", "12x"], "--size"),
        (["--size", "4x4"], "--size"),
        (["--objects-per-image", "3-9"], "objects-per-image"),
        (["--objects", "/nonexistent/models"], "models_info.json"),
        (["--images", "x"], "--images"),
        (["--occluders", "2"], "--occluders"),
        (["--occluders", "3-1"], "--occluders"),
        (["--distractors-per-image", "x-1"], "--distractors-per-image"),
        (["--distractors-per-image", "3-1"], "--distractors-per-image"),
        (["--objects-per-image", "4-2"], "--objects-per-image"),
        (["--camera", "/nonexistent/camera.json"], "--camera"),
        (["--sensor", "kinect"], "--sensor"),
        (["--appearance", "glossy"], "--appearance"),
        (["--placement", "pile"], "--placement"),
    ],
)
def test_bad_input_one_line_error(tmp_path, capsys, args, message):
    assert main(["synth", "--out", str(tmp_path / "bad"), "--quiet", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()


def test_an_out_folder_that_cannot_be_made_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = blocker / "ds"
    assert main(["synth", "--out", str(out), "--images", "1", "--size", "60x80", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out) in err and "Traceback" not in err


def test_models_dir_and_distractors(shared_data, tmp_path):
    lmo = shared_data / "lmo_models" / "models"
    ycbv = shared_data / "ycbv_models"
    if not (lmo.is_dir() and ycbv.is_dir()):
        pytest.skip("lmo/ycbv models absent")
    out = tmp_path / "lmo"
    args = ["--objects", str(lmo), "--obj-ids", "1,5", "--objects-per-image", "2-2"]
    args += ["--distractors", str(ycbv), "--images", "1", "--size", "60x80", "--quiet"]
    assert main(["synth", "--out", str(out), *args]) == 0
    gt = bop.load_scene_gt(out / "train" / "000000" / "scene_gt.json")[0]
    assert sorted(g.obj_id for g in gt) == [1, 5]  # distractors are not in the ground truth
    assert sorted(bop.load_models_info(out / "models" / "models_info.json")) == [1, 5]


def test_background_image_has_no_depth(tmp_path):
    out = tmp_path / "bg"
    args = ["--images", "1", "--size", "60x80", "--background", "image", "--quiet"]
    assert main(["synth", "--out", str(out), *args]) == 0
    sdir = out / "train" / "000000"
    depth = read_depth(sdir / "depth" / "000000.png", DEPTH_SCALE)
    n = len(bop.load_scene_gt(sdir / "scene_gt.json")[0])
    union = np.zeros_like(depth, bool)
    for k in range(n):
        union |= read_mask(sdir / "mask_visib" / f"000000_{k:06d}.png")
    assert np.array_equal(depth > 0, union)  # only objects have depth; no distractors here


def test_augment_depth_noise_model_and_holes():
    from so3pose.data import augment

    rng = np.random.default_rng(0)
    depth = np.full((200, 200), 1.0, np.float32)
    depth[:, :20] = 0.0  # a missing band: its border is an edge
    noisy = augment.add_depth_noise(depth, rng, edge_dropout=1.0, n_holes=(1, 1))
    valid = noisy > 0
    assert not valid[:, :21].any()  # missing stays missing, edge pixels dropped
    assert (~valid[:, 21:]).sum() > 0  # one hole
    sigma = float(augment.depth_noise_sigma(1.0))
    assert abs(np.std(noisy[valid] - 1.0) / sigma - 1) < 0.05  # Nguyen et al. axial model
    rgb = np.random.default_rng(1).integers(0, 256, (32, 32, 3)).astype(np.uint8)
    j1 = augment.color_jitter(rgb, np.random.default_rng(2))
    j2 = augment.color_jitter(rgb, np.random.default_rng(2))
    assert j1.dtype == np.uint8 and j1.shape == rgb.shape and np.array_equal(j1, j2)
    b = augment.blur(rgb, np.random.default_rng(0), max_sigma=3.0)  # sigma 1.9 px
    assert b.shape == rgb.shape and b.std() < rgb.std()


def test_refuses_to_mix_settings_in_one_folder(tmp_path, capsys):
    out = tmp_path / "mix"
    small = ["--images", "1", "--size", "60x80", "--quiet"]
    assert main(["synth", "--out", str(out), *small]) == 0
    assert main(["synth", "--out", str(out), *small, "--seed", "3"]) == 2
    subset = ["--obj-ids", "1,2", "--objects-per-image", "1-2", "--split", "test"]
    assert main(["synth", "--out", str(out), *small, *subset]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "settings" in err[0] and "other objects" in err[1]
    assert not (out / "test").exists()


def _visible_fractions(cfg: SynthConfig, n_scenes: int, gt_ids, distractors) -> np.ndarray:
    meshes = demo_objects()
    r = Renderer(meshes, cfg.height, cfg.width)
    K = scaled_K(cfg.height, cfg.width)
    vis = []
    for s in range(n_scenes):
        rng = np.random.default_rng(s)
        scene = sample_scene(rng, r, gt_ids, distractors, cfg, K)
        vis += [i["visib_fract"] for i in render_image(r, scene, K, False, rng)["info"]]
    return np.array(vis)


def test_occluders_hide_part_of_the_objects():
    # the low L-block and duck in the ground truth; the taller bottle, mug, mallet as clutter
    base = dict(height=96, width=128, objects_per_image=(2, 2), n_distractors=(0, 0))
    base["rotations"] = "upper"
    clear = _visible_fractions(SynthConfig(**base), 12, [3, 5], [1, 4, 6])
    hidden = _visible_fractions(SynthConfig(**base, occluders=(2, 2)), 12, [3, 5], [1, 4, 6])
    assert np.median(clear) > 0.95 and np.mean(clear < 0.7) < 0.1
    assert np.median(hidden) < 0.85 and np.mean(hidden < 0.7) > 0.3
    # without clutter models there is nothing to occlude with: the scenes are unchanged
    same = _visible_fractions(SynthConfig(**base, occluders=(2, 2)), 12, [3, 5], [])
    np.testing.assert_array_equal(same, _visible_fractions(SynthConfig(**base), 12, [3, 5], []))


def test_occluder_and_distractor_options(tmp_path, shared_data):
    ycbv = shared_data / "ycbv_models"
    if not (ycbv / "models_info.json").is_file():
        pytest.skip("ycbv models absent")
    out = tmp_path / "occ"
    args = ["--images", "1", "--size", "60x80", "--quiet", "--distractors", str(ycbv)]
    assert main(["synth", "--out", str(out), *args, "--occluders", "1-2",
                 "--distractors-per-image", "0-1"]) == 0  # fmt: skip
    stamp = bop.load_json(out / "train" / ".synth_config.json")
    assert stamp["occluders"] == [1, 2] and stamp["n_distractors"] == [0, 1]
    # the default is not stamped, so splits rendered before the option still match
    assert main(["synth", "--out", str(tmp_path / "plain"), *args]) == 0
    assert "occluders" not in bop.load_json(tmp_path / "plain" / "train" / ".synth_config.json")


def test_two_test_splits_keep_their_own_targets(tmp_path):
    from so3pose import scoring

    out = tmp_path / "two"
    small = ["--size", "60x80", "--quiet", "--obj-ids", "1,2,3", "--objects-per-image", "2-3"]
    assert main(["synth", "--out", str(out), "--split", "test", "--images", "2", *small]) == 0
    first = (out / "test_targets_bop19.json").read_bytes()
    args = ["--split", "test_b", "--images", "3", "--seed", "4", *small]
    assert main(["synth", "--out", str(out), *args]) == 0
    assert (out / "test_targets_bop19.json").read_bytes() == first  # not overwritten
    own = bop.load_targets(out / "test_b_targets_bop19.json")
    assert {t.im_id for t in own} == {0, 1, 2}
    assert bop.default_targets(out, "test_b") == out / "test_b_targets_bop19.json"
    assert scoring.resolve_targets(out, "test_b", None) == own
    assert scoring.resolve_targets(out, "test", None) == bop.load_targets(
        out / "test_targets_bop19.json"
    )
    # a BOP split type without its own file (test_primesense) falls back to the dataset's
    assert bop.default_targets(out, "test_primesense") == out / "test_targets_bop19.json"
    assert bop.default_targets(out, "train") is None


def test_camera_and_structured_light_sensor(tmp_path, capsys):
    cam = tmp_path / "cam.json"
    cam.write_text('{"fx": 300.0, "fy": 310.0, "cx": 60.5, "cy": 47.0}')
    out = tmp_path / "sl"
    args = ["--split", "test", "--images", "2", "--size", "96x128", "--quiet", "--noise"]
    assert main(["synth", "--out", str(out), *args, "--camera", str(cam),
                 "--sensor", "structured-light"]) == 0  # fmt: skip
    doc = json.loads((out / "camera.json").read_text())
    assert (doc["fx"], doc["fy"], doc["cx"], doc["cy"]) == (300.0, 310.0, 60.5, 47.0)
    split = BopSplit(out, "test")
    d = split[0].depth
    steps = d[d > 0] / 0.001
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-3)  # the sensor's 1 mm steps
    (tmp_path / "bad.json").write_text('{"fx": 300.0}')
    assert main(["synth", "--out", str(tmp_path / "b"), *args, "--camera",
                 str(tmp_path / "bad.json")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "missing key" in err
    # the Gaussian model is not stamped: splits made with it before the option stay valid
    # caches; the command line's default sensor (structured light) is stamped
    out2 = tmp_path / "plain"
    assert main(["synth", "--out", str(out2), *args, "--sensor", "gaussian"]) == 0
    marker = json.loads((out2 / "test" / ".synth_config.json").read_text())
    assert "sensor" not in marker and "camera" not in marker
    out3 = tmp_path / "default"
    assert main(["synth", "--out", str(out3), *args]) == 0
    marker = json.loads((out3 / "test" / ".synth_config.json").read_text())
    assert marker["sensor"] == "structured-light"


def test_one_writer_per_split(tmp_path, capsys):
    import subprocess
    import sys

    from so3pose.data.synth import LOCK_NAME

    out = tmp_path / "locked"
    small = ["--images", "1", "--size", "60x80", "--quiet"]
    lock = out / "train" / LOCK_NAME
    lock.parent.mkdir(parents=True)
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock.write_text(str(live.pid))  # a live writer holds the split
        assert main(["synth", "--out", str(out), *small]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"pid {live.pid}" in err[0] and "train" in err[0]
        assert not (out / "train" / "000000").exists()
    finally:
        live.kill()
        live.wait()
    lock.write_text(str(live.pid))  # its writer is gone: the lock is stale
    assert main(["synth", "--out", str(out), *small]) == 0
    assert not lock.exists() and (out / "train" / "000000" / "scene_gt.json").is_file()


def test_a_lock_without_a_pid_is_held_while_fresh(tmp_path, capsys):
    import os

    from so3pose.data.synth import LOCK_NAME

    out = tmp_path / "fresh"
    small = ["--images", "1", "--size", "60x80", "--quiet"]
    lock = out / "train" / LOCK_NAME
    lock.parent.mkdir(parents=True)
    lock.write_text("")  # a writer between creating the lock and writing its pid
    assert main(["synth", "--out", str(out), *small]) == 2
    assert "another so3pose synth is writing" in capsys.readouterr().err
    os.utime(lock, (0, 0))  # an empty lock from long ago: its writer died
    assert main(["synth", "--out", str(out), *small]) == 0
    assert not lock.exists()
