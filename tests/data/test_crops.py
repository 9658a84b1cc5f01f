"""Object-centred crops against a brute-force reference (a plain loop over the pixels)."""

import numpy as np
import pytest

from so3pose.data.bop_images import Frame, Instance
from so3pose.data.crops import crop_pixels, make_crop, perturb_mask, stack_crops
from so3pose.errors import So3poseError
from so3pose.geometry.rotations import random_rotmat

H, W = 24, 32
K = np.array([[30.0, 0.0, 15.5], [0.0, 31.0, 12.0], [0.0, 0.0, 1.0]])


def _frame(seed: int = 0) -> tuple[Frame, Instance, np.ndarray]:
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0:H, 0:W]
    depth = (0.6 + 0.004 * uu + 0.002 * vv + rng.uniform(0, 0.001, (H, W))).astype(np.float32)
    depth[rng.random((H, W)) < 0.1] = 0.0  # holes
    mask = (uu - 14) ** 2 / 49 + (vv - 11) ** 2 / 25 < 1.0
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    R, t = random_rotmat(1, rng)[0], np.array([0.01, -0.02, 0.62])
    inst = Instance(obj_id=4, R=R, t=t, visib_fract=1.0, mask_visib=mask, gt_idx=0)
    frame = Frame(scene_id=0, im_id=0, rgb=rgb, depth=depth, K=K, instances=[inst])
    kp_obj = rng.normal(0.0, 0.05, (9, 3))
    return frame, inst, kp_obj


def _brute_points(frame: Frame, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera points and colours of the mask's pixels with depth, by a loop over the pixels."""
    pts, cols = [], []
    for v in range(H):
        for u in range(W):
            z = float(frame.depth[v, u])
            if mask[v, u] and z > 0:
                x = (u + 0.5 - K[0, 2]) / K[0, 0] * z
                y = (v + 0.5 - K[1, 2]) / K[1, 1] * z
                pts.append((x, y, z))
                cols.append(frame.rgb[v, u] / 255.0)
    return np.array(pts), np.array(cols)


def _brute_diamond(mask: np.ndarray, r: int) -> np.ndarray:
    """Dilation (r > 0) / erosion (r < 0) by the diamond |du| + |dv| <= |r|, pixels outside = 0."""
    out = np.zeros_like(mask)
    a = abs(r)
    for v in range(H):
        for u in range(W):
            vals = [
                mask[v + dv, u + du] if 0 <= v + dv < H and 0 <= u + du < W else False
                for dv in range(-a, a + 1)
                for du in range(-a, a + 1)
                if abs(du) + abs(dv) <= a
            ]
            out[v, u] = any(vals) if r > 0 else all(vals)
    return out


def _rows(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T[::-1])]


def test_all_points_match_the_pixel_loop() -> None:
    frame, inst, kp_obj = _frame()
    ref, ref_rgb = _brute_points(frame, inst.mask_visib)
    crop = make_crop(frame, inst, kp_obj, len(ref), np.random.default_rng(1))
    assert crop is not None and crop.n_distinct == len(ref)
    np.testing.assert_allclose(crop.centre, ref.mean(0), atol=1e-9)
    got = crop.points.astype(np.float64) + crop.centre
    np.testing.assert_allclose(_rows(got), _rows(ref), atol=1e-6)
    # colour of each point: that of its own pixel
    order_got, order_ref = np.lexsort(got.T[::-1]), np.lexsort(ref.T[::-1])
    np.testing.assert_allclose(crop.rgb[order_got], ref_rgb[order_ref], atol=1e-6)
    assert crop.fg.all()
    np.testing.assert_allclose(crop.kp + crop.centre, kp_obj @ inst.R.T + inst.t, atol=1e-6)
    np.testing.assert_allclose(crop.obj_coords @ inst.R.T + inst.t, got, atol=1e-6)
    norms = np.linalg.norm(crop.normals, axis=1)
    assert np.all((np.abs(norms - 1.0) < 1e-4) | (norms == 0.0))  # unit, or zero (no normal)


def test_subsample_and_padding() -> None:
    frame, inst, kp_obj = _frame(1)
    ref, _ = _brute_points(frame, inst.mask_visib)
    few = make_crop(frame, inst, kp_obj, 20, np.random.default_rng(0))
    assert few is not None and few.points.shape == (20, 3)
    got = few.points.astype(np.float64) + few.centre
    assert len(np.unique(got.round(9), axis=0)) == 20  # distinct when there are enough
    d = np.abs(got[:, None] - ref[None]).max(-1).min(1)
    assert d.max() < 1e-6  # every point is a pixel of the mask
    np.testing.assert_allclose(few.centre, ref.mean(0), atol=1e-9)  # the mean of all of them
    many = make_crop(frame, inst, kp_obj, 3 * len(ref), np.random.default_rng(0))
    assert many is not None
    got = many.points.astype(np.float64) + many.centre
    assert len(np.unique(got.round(9), axis=0)) == len(ref)  # all, then repeats


@pytest.mark.parametrize("r", [-2, -1, 1, 2])
def test_perturb_mask_matches_diamond_loop(r: int) -> None:
    frame, inst, _ = _frame()
    np.testing.assert_array_equal(
        perturb_mask(inst.mask_visib, r), _brute_diamond(inst.mask_visib, r)
    )


def test_segmentation_noise_flags_foreign_points() -> None:
    frame, inst, kp_obj = _frame()
    seen = set()
    for seed in range(12):
        crop = make_crop(frame, inst, kp_obj, 500, np.random.default_rng(seed), seg_noise_px=2)
        assert crop is not None
        got = crop.points.astype(np.float64) + crop.centre
        true, _ = _brute_points(frame, inst.mask_visib)
        on_true = np.abs(got[:, None] - true[None]).max(-1).min(1) < 1e-6
        np.testing.assert_array_equal(crop.fg, on_true)
        seen.add(crop.n_distinct)
        np.testing.assert_allclose(crop.kp + crop.centre, kp_obj @ inst.R.T + inst.t, atol=1e-6)
    n_true = len(_brute_points(frame, inst.mask_visib)[0])
    assert min(seen) < n_true < max(seen)  # some crops eroded, some dilated


def test_too_few_points_and_bad_input() -> None:
    frame, inst, kp_obj = _frame()
    small = np.zeros((H, W), bool)
    small[10:12, 10:13] = True
    inst_small = Instance(4, inst.R, inst.t, 1.0, small)
    assert make_crop(frame, inst_small, kp_obj, 64, np.random.default_rng(0)) is None
    with pytest.raises(So3poseError, match="no visible mask"):
        make_crop(
            frame, Instance(4, inst.R, inst.t, 1.0, None), kp_obj, 64, np.random.default_rng(0)
        )
    with pytest.raises(So3poseError, match="differ in shape"):
        crop_pixels(frame.depth, np.zeros((H, W + 1), bool))
    with pytest.raises(So3poseError, match="no crops"):
        stack_crops([])


def test_stack_crops() -> None:
    frame, inst, kp_obj = _frame()
    crops = [make_crop(frame, inst, kp_obj, 16, np.random.default_rng(s)) for s in range(3)]
    z = stack_crops([c for c in crops if c is not None])
    assert (
        z["points"].shape == (3, 16, 3) and z["kp"].shape == (3, 9, 3) and z["R"].shape == (3, 3, 3)
    )
    assert z["obj_id"].tolist() == [4, 4, 4]
