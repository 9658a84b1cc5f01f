"""Tests of so3pose.data.sampling: point sampling from depth and FFB6D targets."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bop_fixture import OBJECTS, write_tiny_bop  # noqa: E402

from so3pose.data import sampling  # noqa: E402
from so3pose.data.bop_images import BopSplit  # noqa: E402
from so3pose.errors import So3poseError  # noqa: E402
from so3pose.geometry import project_points  # noqa: E402

KEYPOINTS = {
    1: {"kp": np.random.default_rng(1).normal(0, 0.05, (8, 3)), "ctr": np.array([0.01, -0.02, 0])},
    2: {"kp": np.random.default_rng(2).normal(0, 0.05, (8, 3)), "ctr": np.zeros(3)},
    5: {"kp": np.random.default_rng(5).normal(0, 0.05, (8, 3)), "ctr": np.array([-0.01, 0.015, 0])},
}


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    tiny = write_tiny_bop(tmp_path_factory.mktemp("ds"), n_images=1)
    return BopSplit(tiny.root, "test")[0]


def test_choose_indices_subset_and_padding(rng):
    idx = sampling.choose_indices(1000, 300, rng)
    assert idx.shape == (300,) and len(np.unique(idx)) == 300 and idx.max() < 1000
    pad = sampling.choose_indices(7, 30, rng)
    counts = np.bincount(pad, minlength=7)
    assert pad.shape == (30,) and counts.min() >= 4 and counts.max() <= 5  # every point used
    with pytest.raises(sampling.TooFewPoints):
        sampling.choose_indices(0, 5, rng)


def test_sample_points_are_backprojected_valid_pixels(frame, rng):
    s = sampling.sample_points(frame.depth, frame.K, 500, rng)
    H, W = frame.depth.shape
    assert s["points"].shape == (500, 3) and s["normals"].shape == (500, 3)
    assert s["n_valid"] == int((frame.depth > 0).sum())
    assert len(np.unique(s["pix_full"])) == 500
    np.testing.assert_array_equal(s["pix_idx"], s["pix_full"])
    v, u = np.divmod(s["pix_full"], W)
    z = frame.depth[v, u].astype(np.float64)
    assert np.all(z > 0)
    K = frame.K
    x = (u + 0.5 - K[0, 2]) / K[0, 0] * z
    y = (v + 0.5 - K[1, 2]) / K[1, 1] * z
    expected = np.stack([x, y, z], 1)
    np.testing.assert_allclose(s["points"], expected, rtol=1e-12, atol=1e-12)
    norms = np.linalg.norm(s["normals"], axis=1)
    assert np.all((np.abs(norms - 1) < 1e-5) | (norms == 0))
    assert np.all(np.sum(s["normals"] * s["points"], axis=1) <= 1e-9)  # towards the camera


def test_sample_points_pads_when_few_and_skips_below_minimum(frame, rng):
    n_valid = int((frame.depth > 0).sum())
    s = sampling.sample_points(frame.depth, frame.K, 2 * n_valid + 3, rng)
    assert len(np.unique(s["pix_full"])) == n_valid  # all used, then repeated
    depth = np.zeros_like(frame.depth)
    depth.reshape(-1)[:399] = 1.0
    with pytest.raises(sampling.TooFewPoints, match="399"):
        sampling.sample_points(depth, frame.K, 100, rng)
    assert issubclass(sampling.TooFewPoints, So3poseError)
    depth.reshape(-1)[:400] = 1.0
    assert sampling.sample_points(depth, frame.K, 100, rng)["points"].shape == (100, 3)
    with pytest.raises(sampling.TooFewPoints):
        sampling.sample_points(np.zeros((96, 128)), frame.K, 100, rng)


@pytest.mark.parametrize("scale", [0.5, 0.37, 1.5])
def test_image_scale_pix_idx_matches_projection_with_scaled_K(frame, rng, scale):
    H, W = frame.depth.shape
    s = sampling.sample_points(frame.depth, frame.K, 800, rng, image_scale=scale)
    H2, W2 = sampling.scaled_size(H, W, scale)
    K2 = sampling.scale_intrinsics(frame.K, H, W, scale)
    xy = project_points(s["points"], K2)
    u2 = np.clip(np.floor(xy[:, 0]).astype(int), 0, W2 - 1)
    v2 = np.clip(np.floor(xy[:, 1]).astype(int), 0, H2 - 1)
    np.testing.assert_array_equal(s["pix_idx"], v2 * W2 + u2)
    assert sampling.resize_rgb(frame.rgb, scale).shape == (H2, W2, 3)


def test_votes_from_offsets_equal_gt_keypoints(frame, rng):
    obj_ids = [1, 2, 5]
    s = sampling.sample_points(frame.depth, frame.K, 6000, rng)
    tg = sampling.build_targets(s["points"], s["pix_full"], frame.instances, obj_ids, KEYPOINTS)
    assert tg["kp_ofst"].shape == (8, 6000, 3) and tg["ctr_ofst"].shape == (1, 6000, 3)
    # float32, as in the Batch.
    p = s["points"].astype(np.float32).astype(np.float64)
    kp_ofst = tg["kp_ofst"].astype(np.float32).astype(np.float64)
    ctr_ofst = tg["ctr_ofst"].astype(np.float32).astype(np.float64)
    n_fg = 0
    for j, inst in enumerate(frame.instances):
        sel = tg["inst_idx"] == j
        n_fg += sel.sum()
        assert sel.sum() > 20
        kp_gt = KEYPOINTS[inst.obj_id]["kp"] @ inst.R.T + inst.t
        ctr_gt = inst.R @ KEYPOINTS[inst.obj_id]["ctr"] + inst.t
        votes = p[sel][None] - kp_ofst[:, sel]  # (K, n, 3)
        assert np.abs(votes - kp_gt[:, None]).max() < 1e-6
        assert np.abs(p[sel] - ctr_ofst[0, sel] - ctr_gt).max() < 1e-6
    bg = tg["labels"] == 0
    assert n_fg + bg.sum() == 6000 and bg.sum() > 100
    assert np.all(tg["kp_ofst"][:, bg] == 0) and np.all(tg["ctr_ofst"][:, bg] == 0)


def test_labels_match_masks_and_class_mapping(frame, rng):
    obj_ids = [2, 1]  # object 5 is background; classes: 2 -> 1, 1 -> 2
    s = sampling.sample_points(frame.depth, frame.K, 3000, rng)
    tg = sampling.build_targets(s["points"], s["pix_full"], frame.instances, obj_ids, KEYPOINTS)
    expected = np.zeros(3000, dtype=np.int64)
    for inst in frame.instances:
        in_mask = inst.mask_visib.reshape(-1)[s["pix_full"]]
        if inst.obj_id in obj_ids:
            expected[in_mask] = obj_ids.index(inst.obj_id) + 1
    np.testing.assert_array_equal(tg["labels"], expected)
    assert set(np.unique(tg["labels"]).tolist()) == {0, 1, 2}
    inst5 = [inst for inst in frame.instances if inst.obj_id == 5][0]
    assert not np.any(tg["labels"][inst5.mask_visib.reshape(-1)[s["pix_full"]]])


def test_masked_points_lie_on_the_plates(frame, rng):
    # Depth quantisation is 0.1 mm; the plates are exact planes z_obj = 0 inside a square.
    s = sampling.sample_points(frame.depth, frame.K, 3000, rng)
    tg = sampling.build_targets(s["points"], s["pix_full"], frame.instances, [1, 2, 5], KEYPOINTS)
    for j, inst in enumerate(frame.instances):
        p_obj = (s["points"][tg["inst_idx"] == j] - inst.t) @ inst.R
        side, (ox, oy) = OBJECTS[inst.obj_id]
        assert np.abs(p_obj[:, 2]).max() < 1e-4
        assert np.abs(p_obj[:, 0] - ox).max() <= side / 2 + 1e-4
        assert np.abs(p_obj[:, 1] - oy).max() <= side / 2 + 1e-4


def test_target_errors(frame, rng):
    s = sampling.sample_points(frame.depth, frame.K, 100, rng)
    with pytest.raises(So3poseError, match="object 5 has no keypoints"):
        kps = {k: v for k, v in KEYPOINTS.items() if k != 5}
        sampling.build_targets(s["points"], s["pix_full"], frame.instances, [1, 5], kps)
    no_mask = [type(i)(i.obj_id, i.R, i.t, i.visib_fract, None) for i in frame.instances]
    with pytest.raises(So3poseError, match="mask"):
        sampling.build_targets(s["points"], s["pix_full"], no_mask, [1], KEYPOINTS)
    with pytest.raises(So3poseError):
        sampling.scaled_size(10, 10, 0.0)


# --- support plane and even sampling -------------------------------------------------------

K_VGA = np.array([[572.0, 0.0, 320.0], [0.0, 572.0, 240.0], [0.0, 0.0, 1.0]])


def _table_scene(small=(400, 300, 12), big=(100, 80, 100)):
    """640x480 depth of a tilted table (1.0-1.5 m) with a big box and a small far object.

    Returns (depth, small object's (M,) flat pixels). The boxes are fronto-parallel patches 5 cm
    in front of the table (the small one ``12 x 12`` pixels, about 2.5 cm at 1.2 m).
    """
    H, W = 480, 640
    v, u = np.mgrid[0:H, 0:W]
    y = (v + 0.5 - K_VGA[1, 2]) / K_VGA[1, 1]
    depth = 1.2 / (1.0 + 0.5 * y)  # the plane through (0, 0, 1.2) with normal ~ (0, 0.5, 1)
    for u0, v0, s in (small, big):
        if s == 0:
            continue
        depth[v0 : v0 + s, u0 : u0 + s] = depth[v0 : v0 + s, u0 : u0 + s].min() - 0.05
    u0, v0, s = small
    obj = (np.arange(v0, v0 + s)[:, None] * W + np.arange(u0, u0 + s)[None]).reshape(-1)
    return depth.astype(np.float32), obj


def test_plane_distance_image_equals_distances_of_backprojected_points(rng):
    from so3pose.geometry import backproject_pixels
    from so3pose.geometry.plane import Plane, plane_distances

    depth = rng.uniform(0.5, 2.0, (30, 40)).astype(np.float32)
    K = np.array([[50.0, 0.7, 20.0], [0.0, 55.0, 14.0], [0.0, 0.0, 1.0]])  # with skew
    pix = np.arange(depth.size)
    plane = Plane(np.array([0.3, -0.4, np.sqrt(0.75)]), -1.1, 1.0)
    expected = plane_distances(backproject_pixels(depth, K, pix), plane)
    got = sampling.plane_distance_image(depth, K, plane).reshape(-1)
    np.testing.assert_allclose(got, expected, atol=1e-5)  # float32 image


def test_split_off_plane_drops_the_table_only(rng):
    depth, obj = _table_scene()
    pix = np.flatnonzero(depth > 0)
    kept = sampling.split_off_plane(depth, K_VGA, pix, rng)[0]
    assert set(obj.tolist()) <= set(kept.tolist())
    assert len(kept) == len(obj) + 100 * 100  # the two boxes, nothing of the table


def test_split_off_plane_gives_the_table_as_a_mask(rng):
    """The pixels left out are exactly the valid table pixels, and sample_points returns them
    (None without drop_plane or without a plane)."""
    depth, _ = _table_scene()
    depth[:5] = 0.0  # some pixels without depth: neither kept nor on the plane
    pix = np.flatnonzero(depth > 0)
    kept, on_plane = sampling.split_off_plane(depth, K_VGA, pix, rng)
    assert on_plane is not None and on_plane.shape == depth.shape
    flat = on_plane.reshape(-1)
    assert not flat[kept].any() and not flat[depth.reshape(-1) == 0].any()
    np.testing.assert_array_equal(np.sort(np.r_[kept, np.flatnonzero(flat)]), pix)
    s = sampling.sample_points(depth, K_VGA, 256, rng, drop_plane=True)
    assert s["plane_mask"] is not None and s["plane_mask"].sum() == flat.sum()
    assert sampling.sample_points(depth, K_VGA, 256, rng)["plane_mask"] is None
    noise = rng.uniform(0.5, 2.0, (120, 160)).astype(np.float32)
    assert sampling.split_off_plane(noise, K_VGA, np.flatnonzero(noise > 0), rng)[1] is None


def test_split_off_plane_keeps_all_without_a_dominant_plane(rng):
    depth = rng.uniform(0.5, 2.0, (120, 160)).astype(np.float32)  # no plane at all
    pix = np.flatnonzero(depth > 0)
    np.testing.assert_array_equal(sampling.split_off_plane(depth, K_VGA, pix, rng)[0], pix)
    table, _ = _table_scene(small=(0, 0, 0), big=(0, 0, 0))  # nothing but the table
    pix = np.flatnonzero(table > 0)
    np.testing.assert_array_equal(sampling.split_off_plane(table, K_VGA, pix, rng)[0], pix)


def test_small_far_object_receives_points_with_drop_plane():
    depth, obj = _table_scene()
    on_obj = {True: [], False: []}
    for seed in range(20):
        for drop in (True, False):
            s = sampling.sample_points(depth, K_VGA, 1024, np.random.default_rng(seed),
                                       drop_plane=drop)  # fmt: skip
            on_obj[drop].append(int(np.isin(s["pix_full"], obj).sum()))
    # 144 of 10144 off-plane pixels: 14.5 points expected, evenly spread -> 14 or 15
    assert min(on_obj[True]) >= 13
    # the uniform draw over the whole frame (0.48 expected) leaves it below the 3 points a
    # pose needs in most draws: this is what the option fixes
    assert np.mean(np.array(on_obj[False]) >= 3) < 0.2


def test_choose_evenly_is_uniform_per_pixel_and_even_per_region():
    W, H = 64, 48
    pix = np.arange(W * H)[::3]  # 1024 pixels
    n = 128
    counts = np.zeros(len(pix))
    # a 10 x 10 pixel region not aligned with the Z-order blocks: 33 pixels, 4.1 points
    region = np.isin(pix, (np.arange(10, 20)[:, None] * W + np.arange(30, 40)).reshape(-1))
    even, uniform = [], []
    for seed in range(400):
        idx = sampling.choose_evenly(pix, W, n, np.random.default_rng(seed))
        assert idx.shape == (n,) and len(np.unique(idx)) == n
        counts[idx] += 1
        even.append(int(region[idx].sum()))
        uniform.append(
            int(region[sampling.choose_indices(len(pix), n, np.random.default_rng(seed))].sum())
        )
    # inclusion probability n / M = 1/8 for every pixel (400 draws: 50 +- 7)
    assert abs(counts.mean() - 50) < 1e-9 and counts.min() > 25 and counts.max() < 80
    assert abs(np.mean(even) - region.sum() * n / len(pix)) < 0.2
    # the region's count varies far less than under a uniform draw, and is never 0
    assert min(even) >= 2 and min(uniform) == 0
    assert np.var(even) < 0.5 * np.var(uniform)
    # fewer pixels than points: every pixel used, as choose_indices
    few = sampling.choose_evenly(pix[:10], W, 25, np.random.default_rng(0))
    assert np.bincount(few, minlength=10).min() >= 2


def test_morton_codes_interleave_bits():
    rng = np.random.default_rng(3)
    u, v = rng.integers(0, 2**16, 50), rng.integers(0, 2**16, 50)
    expected = [
        sum(((int(a) >> b) & 1) << (2 * b) | ((int(c) >> b) & 1) << (2 * b + 1) for b in range(16))
        for a, c in zip(u, v, strict=True)
    ]
    assert sampling._morton_codes(u, v).tolist() == expected
