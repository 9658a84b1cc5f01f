"""Overlays a person can read: each half at least 640x480, object names in a legend."""

import numpy as np
import pytest

from so3pose import viz
from so3pose.geometry.camera import project_points

K = np.array([[286.2, 0.0, 162.6], [0.0, 286.8, 121.0], [0.0, 0.0, 1.0]])


def _cube(n: int = 400, half: float = 0.03) -> np.ndarray:
    rng = np.random.default_rng(0)
    p = rng.uniform(-half, half, (n, 3))
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.sign(p[np.arange(n), axis]) * half
    return p


@pytest.mark.parametrize("shape,scale", [((240, 320), 2), ((120, 160), 4), ((480, 640), 1),
                                         ((64, 80), 8), ((1080, 1920), 1)])  # fmt: skip
def test_display_scale(shape, scale):
    assert viz.display_scale(shape) == scale
    H, W = shape
    assert H * scale >= 480 and W * scale >= 640


def test_enlarge_scales_projections_exactly():
    rgb = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    big, K2 = viz.enlarge(rgb, K, 2)
    assert big.shape == (480, 640, 3) and big.dtype == np.uint8
    x = np.random.default_rng(2).normal(size=(50, 3)) * 0.05 + [0.0, 0.0, 0.6]
    # pixel (u, v) covers [u, u+1): image coordinates double
    np.testing.assert_allclose(project_points(x, K2), 2.0 * np.asarray(project_points(x, K)))
    assert np.allclose(K, viz.enlarge(rgb, K, 1)[1])


def test_compare_overlay_halves_are_enlarged_overlays():
    rgb = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    pts = {1: _cube(), 2: _cube(half=0.02)}
    gt = [
        (1, np.eye(3), np.array([-0.05, 0.0, 0.6]), 1.0),
        (2, np.eye(3), np.array([0.05, 0, 0.6]), 1.0),
    ]
    est = [(1, np.eye(3), np.array([-0.045, 0.0, 0.6]), 0.9)]
    img = viz.compare_overlay(rgb, K, gt, est, pts, names={1: "bottle", 2: "mug"})
    assert img.shape[1] == 2 * 640 + 8 and img.shape[0] > 480
    big, K2 = viz.enlarge(rgb, K, 2)
    left = viz.draw_overlay(big, K2, gt, pts, show_scores=False, label_scale=0.5)
    right = viz.draw_overlay(big, K2, est, pts, label_scale=0.5)
    below_title = slice(48, 480)
    assert np.array_equal(img[below_title, :640], left[below_title])
    assert np.array_equal(img[below_title, 648:], right[below_title])
    band = img[480:]
    assert band.std() > 5  # the legend is drawn
    # the two objects' colours appear in the legend
    for obj_id in (1, 2):
        colour = np.array(viz.object_color(obj_id), np.uint8)
        assert (band == colour).all(axis=-1).sum() > 100


def test_legend_wraps_on_narrow_images():
    names = {i: f"object_{i}" for i in range(1, 7)}
    one = viz.legend(4000, range(1, 7), names)
    narrow = viz.legend(400, range(1, 7), names)
    assert one.shape[1] == 4000 and narrow.shape[1] == 400
    assert narrow.shape[0] >= 3 * (one.shape[0] - 10)


def test_overlays_from_results_reads_the_split(tmp_path):
    from so3pose.data import bop
    from so3pose.data.objects import DEMO_NAMES, demo_objects
    from so3pose.data.synth import SynthConfig, synthesize

    ds = tmp_path / "ds"
    synthesize("demo", ds, SynthConfig(split="test", n_images=3, seed=1, height=64, width=80,
               objects_per_image=(1, 2), distance=(0.3, 0.4)), progress=False)  # fmt: skip
    gts = bop.load_scene_gt(ds / "test" / "000000" / "scene_gt.json")
    ests = [bop.PoseEstimate(0, iid, g.obj_id, 0.8, g.R, g.t) for iid, gs in gts.items()
            for g in gs]  # fmt: skip
    meshes = demo_objects()
    pts = {i: np.asarray(m.sample(500, seed=0)) for i, m in meshes.items()}
    out = viz.overlays_from_results(ds, "test", ests, pts, tmp_path / "ov", 2, DEMO_NAMES)
    assert [p.name for p in out] == ["000000_000000.png", "000000_000001.png"]
    from so3pose.data.bop_images import read_rgb

    img = read_rgb(out[0])
    assert img.shape[0] >= 512 + 20 and img.shape[1] == 2 * 640 + 8  # 64x80 enlarged 8x
