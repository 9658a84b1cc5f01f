"""Tests of so3pose.data.sensor (structured-light depth) and so3pose.data.depth_stats."""

import numpy as np
import pytest

from so3pose.data import depth_stats, sensor
from so3pose.errors import So3poseError

K = np.array([[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])
H, W = 240, 320


def _box_scene(z_box=0.8, z_wall=1.5, box=(120, 200, 80, 160)):
    """A fronto-parallel wall at z_wall with a rectangle (u0, u1, v0, v1) at z_box before it."""
    d = np.full((H, W), z_wall)
    u0, u1, v0, v1 = box
    d[v0:v1, u0:u1] = z_box
    return d


def _analytic_shadow(d, baseline, z_box, box):
    """Wall pixels whose segment to the projector (baseline, 0, 0) crosses the rectangle."""
    u0, u1, v0, v1 = box
    v, u = np.mgrid[0:H, 0:W]
    x = (u + 0.5 - K[0, 2]) / K[0, 0] * d
    y = (v + 0.5 - K[1, 2]) / K[1, 1] * d
    s = (z_box - 0.0) / d  # fraction of the way from the projector (z = 0) to the point
    xs = baseline + s * (x - baseline)
    ys = s * y
    # the rectangle's extent in metres at z_box (pixel edges u0, u1, v0, v1)
    x0, x1 = (u0 - K[0, 2]) / K[0, 0] * z_box, (u1 - K[0, 2]) / K[0, 0] * z_box
    y0, y1 = (v0 - K[1, 2]) / K[1, 1] * z_box, (v1 - K[1, 2]) / K[1, 1] * z_box
    hit = (xs >= x0) & (xs < x1) & (ys >= y0) & (ys < y1)
    return hit & (d > z_box)


@pytest.mark.parametrize("baseline", [0.075, -0.04])
def test_projector_shadow_matches_ray_geometry(baseline):
    box = (120, 200, 80, 160)
    d = _box_scene(box=box)
    got = sensor.projector_shadow(d, K, baseline)
    expected = _analytic_shadow(d, baseline, 0.8, box)
    width = abs(K[0, 0] * baseline * (1 / 0.8 - 1 / 1.5))  # 22.9 / 12.2 px
    assert abs(expected.sum(axis=1).max() - width) <= 1
    np.testing.assert_array_equal(got, expected)  # pixel for pixel
    side = np.flatnonzero(got.any(axis=0))
    assert (side.max() < box[0]) if baseline > 0 else (side.min() >= box[1])


def test_projector_shadow_brute_force_on_random_rows():
    rng = np.random.default_rng(0)
    Kr = np.array([[40.0, 0.0, 20.0], [0.0, 40.0, 0.5], [0.0, 0.0, 1.0]])
    for _ in range(20):
        row = rng.choice([0.0, 0.6, 0.9, 1.3, 2.0], size=40, p=[0.1, 0.2, 0.2, 0.2, 0.3])
        for b in (0.1, -0.1):
            got = sensor.projector_shadow(row[None], Kr, b)[0]
            up = np.arange(40) + 0.5 - np.where(row > 0, Kr[0, 0] * b / np.maximum(row, 1e-9), 0)
            expected = np.zeros(40, bool)
            for u in range(40):  # hidden: a valid pixel on the projector side covers up(u)
                others = range(u + 1, 40) if b > 0 else range(u)  # the projector's side
                expected[u] = row[u] > 0 and any(
                    row[w] > 0 and (up[w] - 0.5 < up[u] if b > 0 else up[w] + 0.5 > up[u])
                    for w in others
                )
            np.testing.assert_array_equal(got, expected)


def test_no_shadow_on_a_plane_and_without_baseline():
    d = _box_scene(box=(0, 0, 0, 0))
    assert not sensor.projector_shadow(d, K, 0.075).any()
    assert not sensor.projector_shadow(_box_scene(), K, 0.0).any()


def test_structured_light_depth_losses_noise_and_steps():
    rng = np.random.default_rng(1)
    d = _box_scene()
    out = sensor.structured_light_depth(d, K, rng)
    valid = out > 0
    shadow = sensor.projector_shadow(d, K, sensor.SensorModel().projector_x)
    assert not valid[shadow].any()  # no depth in the projector's shadow
    steps = out[valid] / 0.001
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-3)  # 1 mm steps
    wall = valid & (np.abs(d - 1.5) < 1e-9)
    sigma = 0.0012 + 0.0019 * (1.5 - 0.4) ** 2
    assert 0.6 * sigma < np.std(out[wall] - 1.5) < 1.4 * sigma
    clean = sensor.SensorModel(projector_x=0, depth_camera_x=0, edge_dropout=0, grazing_deg=90,
                               noise_scale=0, quantum=0, dropout_area=(0, 0))  # fmt: skip
    np.testing.assert_allclose(sensor.structured_light_depth(d, K, rng, clean), d, atol=1e-6)


def test_structured_light_depth_bad_parameters():
    with pytest.raises(So3poseError, match="edge_dropout"):
        sensor.structured_light_depth(_box_scene(), K, np.random.default_rng(0),
                                      sensor.SensorModel(edge_dropout=2.0))  # fmt: skip
    with pytest.raises(So3poseError, match="dropout_area"):
        sensor.SensorModel(dropout_area=(0.5, 0.1)).check()


def test_depth_stats_on_known_images():
    d = _box_scene()
    s = depth_stats.depth_stats([(d, K)])
    assert s.invalid_fraction == 0 and s.invalid_near_edges == 0
    band = depth_stats.edge_band(d, radius=3)
    edges = np.zeros((H, W), bool)  # brute force: a 4-neighbour more than 3 % away
    for v in range(H):
        for u in range(W):
            for dv, du in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                if 0 <= v + dv < H and 0 <= u + du < W:
                    a, c = d[v, u], d[v + dv, u + du]
                    edges[v, u] |= abs(a - c) > 0.03 * min(a, c)
    vv, uu = np.nonzero(edges)
    v, u = np.mgrid[0:H, 0:W]
    near = np.zeros((H, W), bool)
    for ev, eu in zip(vv, uu, strict=True):
        near |= (np.abs(v - ev) <= 3) & (np.abs(u - eu) <= 3)
    np.testing.assert_array_equal(band, near)
    holes = d.copy()
    holes[band] = 0  # every pixel near an edge lost
    s2 = depth_stats.depth_stats([(holes, K)])
    assert s2.invalid_near_edges > 0.9
    assert abs(s2.invalid_fraction - band.mean()) < 1e-12
    # plane noise: white noise of 2 mm on the wall; local 8x8 plane fits leave ~2 mm * sqrt(61/64)
    rng = np.random.default_rng(0)
    flat = np.full((H, W), 1.0) + rng.normal(0, 0.002, (H, W))
    z, rms = depth_stats.plane_patch_noise(flat, K, rng)
    assert len(z) == (H // 8) * (W // 8)
    assert abs(np.median(rms) - 0.002 * np.sqrt(61 / 64)) < 2e-4


def _clean(**kw):
    """A sensor model with every loss and the noise off but those given."""
    base = dict(projector_x=0, depth_camera_x=0, edge_dropout=0, grazing_deg=90, noise_scale=0,
                quantum=0, dropout_area=(0, 0), dark_dropout=0.0)  # fmt: skip
    return sensor.SensorModel(**{**base, **kw})


def test_dark_surfaces_lose_depth_in_blobs_at_the_set_rate():
    """A wall half black, half white: only the black half loses depth, about dark_dropout of
    it, in blobs (a lost pixel's neighbours are mostly lost too)."""
    d = np.full((H, W), 1.0)
    lum = np.ones((H, W))
    lum[:, : W // 2] = 0.0
    lum[:, W // 2 - 10 : W // 2] = 0.15  # a strip at half the dark level: half the rate
    model = _clean(dark_dropout=0.6, dark_level=0.3)
    out = sensor.structured_light_depth(d, K, np.random.default_rng(0), model, luminance=lum)
    lost = out == 0
    assert not lost[:, W // 2 :].any()
    black = lost[:, : W // 2 - 10]
    assert 0.5 < black.mean() < 0.7
    assert 0.15 < lost[:, W // 2 - 10 : W // 2].mean() < 0.45
    assert (black[:, 1:] == black[:, :-1]).mean() > 0.9  # blobs, not salt and pepper
    # without the luminance (or with dark_dropout 0) nothing is lost and the draws are the same
    ref = sensor.structured_light_depth(_box_scene(), K, np.random.default_rng(3))
    no_dark = sensor.SensorModel(dark_dropout=0.0)
    same = sensor.structured_light_depth(
        _box_scene(), K, np.random.default_rng(3), no_dark, luminance=lum
    )
    np.testing.assert_array_equal(ref, same)
    with pytest.raises(So3poseError, match="luminance"):
        sensor.structured_light_depth(d, K, np.random.default_rng(0), model, luminance=lum[:10])
    with pytest.raises(So3poseError, match="dark_dropout"):
        _clean(dark_dropout=1.5).check()


def test_uniform_field_has_uniform_marginals():
    f = sensor._uniform_field((H, W), 8.0, np.random.default_rng(0))
    np.testing.assert_allclose(np.quantile(f, [0.1, 0.5, 0.9]), [0.1, 0.5, 0.9], atol=1e-3)
    assert f.min() >= 0 and f.max() < 1


def test_depth_stats_dark_and_bright_quarters():
    """Invalid pixels exactly on the darkest quarter: dark share 1, bright share 0; no colour:
    NaN."""
    d = np.full((H, W), 1.0)
    rgb = np.full((H, W, 3), 200, np.uint8)
    rgb[:, : W // 4] = 10  # the darkest quarter
    rgb[:, W // 4 : W // 2] = 100
    holes = d.copy()
    holes[:, : W // 4] = 0.0
    s = depth_stats.depth_stats([(holes, K, rgb)])
    assert s.invalid_dark == 1.0 and s.invalid_bright == 0.0
    assert np.isnan(depth_stats.depth_stats([(holes, K)]).invalid_dark)
    dark, bright = depth_stats.dark_bright_masks(rgb)
    assert dark[:, : W // 4].all() and not dark[:, W // 4 :].any() and bright[:, W // 2 :].all()
