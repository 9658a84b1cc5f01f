"""Tests of so3pose.metrics against brute force, analytic cases and symmetry properties."""

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation
from scoring_fixture import fixture_meshes_mm, fixture_models_info

from so3pose import metrics
from so3pose.data import bop


def _rand_pose(rng, scale=0.05):
    R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    return R, rng.normal(scale=scale, size=3) + np.array([0, 0, 0.6])


def _box_points(rng, n=300):
    """Box surface samples made exactly symmetric under the box's symmetry group (m)."""
    box = fixture_meshes_mm()[1]
    samples = np.asarray(box.sample(n, seed=int(rng.integers(1000)))) / 1000.0
    syms = metrics.symmetry_transforms(fixture_models_info()[1])
    return np.concatenate([samples @ s["R"].T + s["t"] for s in syms])


def test_add_zero_for_equal_poses_and_translation_offset(rng):
    pts = rng.normal(size=(500, 3)) * 0.05
    R, t = _rand_pose(rng)
    assert metrics.add(R, t, R, t, pts) == 0.0
    assert metrics.adds(R, t, R, t, pts) == pytest.approx(0.0, abs=1e-15)
    d = np.array([0.003, -0.004, 0.0])
    assert metrics.add(R, t + d, R, t, pts) == pytest.approx(0.005, abs=1e-15)


def test_adds_matches_brute_force_and_is_below_add(rng):
    pts = rng.normal(size=(700, 3)) * np.array([0.05, 0.03, 0.02])
    for _ in range(20):
        R_e, t_e = _rand_pose(rng)
        R_g, t_g = _rand_pose(rng)
        ref = cdist(
            metrics.transform_points(pts, R_g, t_g), metrics.transform_points(pts, R_e, t_e)
        )
        expected = ref.min(axis=1).mean()  # each GT point to its nearest estimated point
        got = metrics.adds(R_e, t_e, R_g, t_g, pts)
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-15)
        assert metrics.adds_naive(R_e, t_e, R_g, t_g, pts) == pytest.approx(expected, rel=1e-12)
        assert got <= metrics.add(R_e, t_e, R_g, t_g, pts) + 1e-15
        assert metrics.add_s(R_e, t_e, R_g, t_g, pts, symmetric=True) == got
        assert metrics.add_s(R_e, t_e, R_g, t_g, pts, symmetric=False) == metrics.add(
            R_e, t_e, R_g, t_g, pts
        )


def test_adds_and_mssd_invariant_under_object_symmetry(rng):
    info = fixture_models_info()[1]
    syms = metrics.symmetry_transforms(info)
    assert len(syms) == 4
    pts = _box_points(rng)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    for _ in range(5):
        R_e, t_e = _rand_pose(rng, 0.01)
        R_g, t_g = _rand_pose(rng, 0.01)
        base_adds = metrics.adds(R_e, t_e, R_g, t_g, pts)
        base_mssd = metrics.mssd(R_e, t_e, R_g, t_g, pts, syms)
        base_mspd = metrics.mspd(R_e, t_e, R_g, t_g, pts, K, syms)
        for s in syms[1:]:
            R_s, t_s = R_e @ s["R"], R_e @ s["t"] + t_e  # estimate moved by the symmetry
            assert metrics.add(R_s, t_s, R_g, t_g, pts) != pytest.approx(
                metrics.add(R_e, t_e, R_g, t_g, pts)
            )
            assert metrics.adds(R_s, t_s, R_g, t_g, pts) == pytest.approx(base_adds, abs=1e-12)
            assert metrics.mssd(R_s, t_s, R_g, t_g, pts, syms) == pytest.approx(
                base_mssd, abs=1e-12
            )
            assert metrics.mspd(R_s, t_s, R_g, t_g, pts, K, syms) == pytest.approx(
                base_mspd, abs=1e-9
            )
            # the symmetric twin of the ground truth has zero MSSD
            R_t, t_t = R_g @ s["R"], R_g @ s["t"] + t_g
            assert metrics.mssd(R_t, t_t, R_g, t_g, pts, syms) == pytest.approx(0, abs=1e-12)
            assert metrics.mssd(R_t, t_t, R_g, t_g, pts, []) > 0.01


def test_mssd_mspd_brute_force_and_analytic(rng):
    pts = rng.normal(size=(200, 3)) * 0.04
    info = bop.ModelInfo(1, 0.2, np.zeros(3), np.ones(3))
    syms = metrics.symmetry_transforms(info)
    R_e, t_e = _rand_pose(rng)
    R_g, t_g = _rand_pose(rng)
    d = metrics.transform_points(pts, R_e, t_e) - metrics.transform_points(pts, R_g, t_g)
    assert metrics.mssd(R_e, t_e, R_g, t_g, pts, syms) == pytest.approx(
        np.linalg.norm(d, axis=1).max(), rel=1e-13
    )
    # MSPD of a pure x shift: fx * dx / Z, largest for the nearest point.
    K = np.array([[600.0, 0, 320], [0, 610.0, 240], [0, 0, 1]])
    dx = np.array([0.01, 0, 0])
    z = metrics.transform_points(pts, R_g, t_g)[:, 2]
    assert metrics.mspd(R_g, t_g + dx, R_g, t_g, pts, K, syms) == pytest.approx(
        600.0 * 0.01 / z.min(), rel=1e-12
    )


@pytest.mark.parametrize("obj_id", [1, 2])
def test_mssd_mspd_equal_naive_references(rng, obj_id):
    info = fixture_models_info()[obj_id]
    info.symmetries_discrete = info.symmetries_discrete or [np.diag([1.0, -1.0, -1.0, 1.0])]
    syms = metrics.symmetry_transforms(info)
    pts = np.asarray(fixture_meshes_mm()[obj_id].sample(2000, seed=1)) / 1000.0
    K = np.array([[600.0, 0, 320], [0, 610.0, 240], [0, 0, 1]])
    for k in range(8):
        R_g, t_g = _rand_pose(rng)
        if k % 2:  # near a symmetric twin: the minimum is not at the identity
            s = syms[int(rng.integers(len(syms)))]
            R_e, t_e = R_g @ s["R"], R_g @ s["t"] + t_g + rng.normal(scale=0.002, size=3)
        else:
            R_e, t_e = _rand_pose(rng)
        assert metrics.mssd(R_e, t_e, R_g, t_g, pts, syms) == pytest.approx(
            metrics.mssd_naive(R_e, t_e, R_g, t_g, pts, syms), rel=1e-12, abs=1e-15
        )
        assert metrics.mspd(R_e, t_e, R_g, t_g, pts, K, syms) == pytest.approx(
            metrics.mspd_naive(R_e, t_e, R_g, t_g, pts, K, syms), rel=1e-12, abs=1e-12
        )


def test_symmetry_transforms_continuous_discretisation():
    info = fixture_models_info()[2]
    syms = metrics.symmetry_transforms(info, max_sym_disc_step=0.01)
    assert len(syms) == int(np.ceil(np.pi / 0.01)) == 315
    np.testing.assert_allclose(syms[0]["R"], np.eye(3), atol=1e-15)
    offset, axis = info.symmetries_continuous[0]["offset"], np.array([0, 0, 1.0])
    on_axis = offset + 0.02 * axis
    for s in syms[::37]:
        assert np.linalg.det(s["R"]) == pytest.approx(1.0)
        np.testing.assert_allclose(s["R"] @ on_axis + s["t"], on_axis, atol=1e-15)
        np.testing.assert_allclose(s["R"] @ axis, axis, atol=1e-15)
    # consecutive samples move a point at radius diameter/2 by at most 0.01 x diameter
    p = offset + np.array([info.diameter / 2, 0, 0])
    step = np.linalg.norm((syms[1]["R"] @ p + syms[1]["t"]) - p)
    assert step <= 0.01 * info.diameter
    # discrete x continuous: (1 + n_disc) x 315
    info.symmetries_discrete = [np.diag([1.0, -1.0, -1.0, 1.0])]
    assert len(metrics.symmetry_transforms(info)) == 2 * 315
    assert len(metrics.symmetry_transforms(bop.ModelInfo(3, 1.0, np.zeros(3), np.ones(3)))) == 1


def _vocap_reference(errors, max_th=0.1):
    """PoseCNN-style VOCap, written out with its rec/prec arrays (independent form)."""
    d = np.sort(np.where(np.asarray(errors) > max_th, np.inf, errors))
    n = len(d)
    acc = np.cumsum(np.ones(n)) / n
    keep = np.isfinite(d)
    rec, prec = d[keep], acc[keep]
    if len(rec) == 0:
        return 0.0
    mrec = np.concatenate(([0.0], rec, [max_th]))
    mpre = np.concatenate(([0.0], prec, [prec[-1]]))
    for i in range(1, len(mpre)):
        mpre[i] = max(mpre[i], mpre[i - 1])
    i = np.where(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / max_th * 100)


def test_auc_vocap(rng):
    assert metrics.auc_vocap(np.zeros(10)) == pytest.approx(100.0)
    assert metrics.auc_vocap(np.full(10, 0.1001)) == 0.0
    assert metrics.auc_vocap([]) == 0.0
    assert metrics.auc_vocap([0.0, np.inf]) == pytest.approx(50.0)  # a missing estimate fails
    assert metrics.auc_vocap([0.0, np.nan]) == pytest.approx(50.0)
    for _ in range(10):
        e = rng.uniform(0, 0.15, size=int(rng.integers(1, 60)))
        e[: len(e) // 4] = 0.02  # ties
        got = metrics.auc_vocap(e)
        assert got == pytest.approx(_vocap_reference(e), abs=1e-10)
        exact = 100 * np.mean(np.clip(0.1 - e, 0, None)) / 0.1  # area under the step curve
        assert exact - 1e-9 <= got <= exact + 100 / len(e) + 1e-9


def test_accuracy_below_is_strict():
    e = np.array([0.0, 0.01, 0.02, np.inf])
    assert metrics.accuracy_below(e, 0.01) == pytest.approx(25.0)
    np.testing.assert_allclose(metrics.accuracy_below(e, [0.005, 0.015, 1.0]), [25, 50, 75])


def test_real_lmo_eggbox_symmetry(shared_data):
    models = shared_data / "lmo_models" / "models_eval"
    info = bop.load_models_info(models / "models_info.json")[10]
    pts = bop.load_model(models, 10).vertices
    syms = metrics.symmetry_transforms(info)
    assert len(syms) == 2
    R_g, t_g = Rotation.from_euler("xyz", [20, -40, 70], degrees=True).as_matrix(), [0, 0, 0.8]
    s = syms[1]
    R_e, t_e = R_g @ s["R"], R_g @ s["t"] + np.asarray(t_g)
    assert metrics.mssd(R_e, t_e, R_g, t_g, pts, syms) == pytest.approx(0.0, abs=1e-12)
    assert metrics.add(R_e, t_e, R_g, t_g, pts) > 0.05  # ADD sees the flip
    assert metrics.adds(R_e, t_e, R_g, t_g, pts) < 0.1 * info.diameter


def _perturbed(R, rng, eps=1e-4):
    """``R`` plus noise of size ``eps``: orthonormal only to ~eps, as real BOP ground truth."""
    return R + rng.uniform(-eps, eps, size=(3, 3))


def test_adds_exact_for_rotations_not_quite_orthonormal(rng):
    # Real ground truth is orthonormal to ~1e-4 only; ADD-S must still be the camera-frame
    # definition (both point sets posed, nearest estimated point per ground-truth point).
    pts = rng.normal(size=(3000, 3)) * np.array([0.08, 0.05, 0.03])
    for k in range(10):
        R_g, t_g = _rand_pose(rng)
        R_g = _perturbed(R_g, rng)
        # k = 0: the ground truth itself (ADD-S 0, below ADD); then nearby and random poses
        R_e, t_e = (R_g, t_g) if k == 0 else _rand_pose(rng)
        if k > 5:
            R_e, t_e = R_g @ Rotation.from_rotvec(rng.normal(scale=0.05, size=3)).as_matrix(), t_g
        R_e = R_e if k == 0 else _perturbed(R_e, rng)
        ref = metrics.adds_naive(R_e, t_e, R_g, t_g, pts)
        got = metrics.adds(R_e, t_e, R_g, t_g, pts)
        assert abs(got - ref) < 1e-9, (k, got, ref)
        assert got <= metrics.add(R_e, t_e, R_g, t_g, pts) + 1e-15
        tree = metrics.estimate_tree(R_e, t_e, pts)  # reused over ground truths
        assert metrics.adds(R_e, t_e, R_g, t_g, pts, est_tree=tree) == got
        assert metrics.add_s(R_e, t_e, R_g, t_g, pts, True, est_tree=tree) == got
    R_g, t_g = _rand_pose(rng)
    R_g = _perturbed(R_g, rng)
    assert metrics.adds(R_g, t_g, R_g, t_g, pts) == 0.0


def test_adds_rejects_a_tree_of_other_points(rng):
    pts = rng.normal(size=(200, 3)) * 0.05
    R, t = _rand_pose(rng)
    with pytest.raises(ValueError, match="estimate_tree"):
        metrics.adds(R, t, R, t, pts, est_tree=metrics.estimate_tree(np.eye(3), np.zeros(3), pts))
    with pytest.raises(ValueError, match="estimate_tree"):
        metrics.adds(R, t, R, t, pts, est_tree=metrics.estimate_tree(R, t, pts[:100]))


def test_mssd_mspd_exact_for_rotations_not_quite_orthonormal(rng, obj_id=1):
    info = fixture_models_info()[obj_id]
    syms = metrics.symmetry_transforms(info)
    pts = _box_points(rng)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    for _ in range(5):
        R_g, t_g = _rand_pose(rng)
        R_e, t_e = _rand_pose(rng, scale=0.01)
        R_g, R_e = _perturbed(R_g, rng), _perturbed(R_e, rng)
        args = (R_e, t_e, R_g, t_g, pts)
        assert abs(metrics.mssd(*args, syms) - metrics.mssd_naive(*args, syms)) < 1e-12
        assert abs(metrics.mspd(*args, K, syms) - metrics.mspd_naive(*args, K, syms)) < 1e-9
        assert metrics.mssd(R_g, t_g, R_g, t_g, pts, syms) == 0.0
