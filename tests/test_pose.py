"""Tests of so3pose.pose: exact poses from exact votes, noise, equivariance, oracle, score, ICP."""

import numpy as np
import pytest
import torch

from so3pose.errors import So3poseError
from so3pose.geometry import geodesic_angle, random_rotmat
from so3pose.pose import (
    DENSE_LABEL_DIST,
    PoseHypothesis,
    dense_labels,
    keypoint_models,
    labels_from_logits,
    oracle_outputs,
    poses_for_batch,
    poses_from_outputs,
)

N_KP = 8


def make_scene(rng, n_obj=3, n_per=200, n_bg=100, obj_ids=(5, 7, 11, 2)):
    """Points on box surfaces of n_obj objects at random poses, exact FFB6D targets.

    Returns dict(points (N, 3), labels (N,), kp_ofst (K, N, 3), ctr_ofst (1, N, 3), kp_model,
    cls_to_obj, gt {obj_id: (R, t)}, model_pts {obj_id: (M, 3)}).
    """
    keypoints, gt, model_pts = {}, {}, {}
    pts, labels = [], []
    ids = list(obj_ids[:n_obj])
    for obj_id in ids:
        half = rng.uniform(0.03, 0.08, 3)
        surf = rng.uniform(-1, 1, (2000, 3)) * half
        face = rng.integers(0, 3, 2000)
        surf[np.arange(2000), face] = np.sign(surf[np.arange(2000), face]) * half[face]
        model_pts[obj_id] = surf
        keypoints[obj_id] = dict(kp=surf[rng.choice(2000, N_KP, replace=False)], ctr=np.zeros(3))
        R = random_rotmat(rng=rng)
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.7, 1.3)])
        gt[obj_id] = (R, t)
        pts.append(surf[rng.choice(2000, n_per, replace=False)] @ R.T + t)
    kp_model, cls_to_obj = keypoint_models(keypoints, ids)
    labels = np.concatenate([np.full(n_per, c) for c in range(1, n_obj + 1)] + [np.zeros(n_bg)])
    pts.append(rng.uniform(-0.5, 0.5, (n_bg, 3)) + [0, 0, 1.5])
    points = np.concatenate(pts)
    ofst = np.zeros((N_KP + 1, len(points), 3))
    for c, obj_id in cls_to_obj.items():
        R, t = gt[obj_id]
        sel = labels == c
        kp_cam = kp_model[c] @ R.T + t
        ofst[:, sel] = points[None, sel] - kp_cam[:, None]
    perm = rng.permutation(len(points))
    return dict(
        points=points[perm],
        labels=labels[perm].astype(np.int64),
        kp_ofst=ofst[:N_KP, perm],
        ctr_ofst=ofst[N_KP:, perm],
        kp_model=kp_model,
        cls_to_obj=cls_to_obj,
        gt=gt,
        model_pts=model_pts,
    )


def run(scene, dtype=torch.float64, **kw):
    return poses_from_outputs(
        torch.tensor(scene["points"], dtype=dtype),
        torch.tensor(scene["labels"]),
        torch.tensor(scene["kp_ofst"], dtype=dtype),
        torch.tensor(scene["ctr_ofst"], dtype=dtype),
        scene["kp_model"],
        scene["cls_to_obj"],
        **kw,
    )


def pose_errors(hyps, gt):
    """(max rotation angle, rad; max translation error, m) over the hypotheses."""
    assert sorted(h.obj_id for h in hyps) == sorted(gt)
    rot = max(float(geodesic_angle(h.R, gt[h.obj_id][0])) for h in hyps)
    trans = max(float(np.linalg.norm(h.t - gt[h.obj_id][1])) for h in hyps)
    return rot, trans


def test_perfect_votes_give_the_gt_pose():
    scene = make_scene(np.random.default_rng(0))
    hyps = run(scene)
    for h in hyps:
        R, t = scene["gt"][h.obj_id]
        assert isinstance(h, PoseHypothesis) and h.R.dtype == np.float64 and h.t.shape == (3,)
        np.testing.assert_allclose(h.R, R, atol=1e-6)
        np.testing.assert_allclose(h.t, t, atol=1e-6)
        assert h.score == pytest.approx(1.0)
    assert pose_errors(hyps, scene["gt"])[0] < 1e-9
    # float32 votes (as from a network): still close to exact.
    rot, trans = pose_errors(run(scene, torch.float32), scene["gt"])
    assert rot < 1e-5 and trans < 1e-5
    # Mixed-precision outputs are voted in float32 (half offsets: ~1e-4 m rounding).
    rot, trans = pose_errors(run(scene, torch.float16), scene["gt"])
    assert rot < 1e-2 and trans < 1e-3


def test_noisy_votes_give_a_close_pose():
    rng = np.random.default_rng(1)
    scene = make_scene(rng, n_per=400)
    scene["kp_ofst"] = scene["kp_ofst"] + rng.normal(0, 0.01, scene["kp_ofst"].shape)
    scene["ctr_ofst"] = scene["ctr_ofst"] + rng.normal(0, 0.01, scene["ctr_ofst"].shape)
    # 20 % of each object's points vote far off (bad voters).
    bad = (scene["labels"] > 0) & (rng.random(len(scene["labels"])) < 0.2)
    scene["ctr_ofst"][:, bad] += rng.uniform(-0.5, 0.5, (1, bad.sum(), 3))
    scene["kp_ofst"][:, bad] += rng.uniform(-0.5, 0.5, (N_KP, bad.sum(), 3))
    hyps = run(scene, torch.float32)
    rot, trans = pose_errors(hyps, scene["gt"])
    assert np.degrees(rot) < 2.0 and trans < 0.003
    obj_to_cls = {o: c for c, o in scene["cls_to_obj"].items()}
    for h in hyps:  # score = inlier fraction (prob = 1 for given labels), ~0.8
        sel = scene["labels"] == obj_to_cls[h.obj_id]
        R, t = scene["gt"][h.obj_id]
        ctr_cam = R @ scene["kp_model"][obj_to_cls[h.obj_id]][-1] + t
        votes = scene["points"][sel] - scene["ctr_ofst"][0, sel]
        expected = np.mean(np.linalg.norm(votes - ctr_cam, axis=1) <= 0.04)
        assert h.score == pytest.approx(expected, abs=0.01) and 0.7 < h.score < 0.9


def test_equivariant_in_pose():
    rng = np.random.default_rng(2)
    scene = make_scene(rng)
    scene["kp_ofst"] = scene["kp_ofst"] + rng.normal(0, 0.01, scene["kp_ofst"].shape)
    scene["ctr_ofst"] = scene["ctr_ofst"] + rng.normal(0, 0.01, scene["ctr_ofst"].shape)
    Rg = random_rotmat(rng=rng)
    rotated = dict(scene)
    for key in ("points", "kp_ofst", "ctr_ofst"):
        rotated[key] = scene[key] @ Rg.T
    h0 = {h.obj_id: h for h in run(scene, tol=1e-12)}
    h1 = {h.obj_id: h for h in run(rotated, tol=1e-12)}
    assert h0.keys() == h1.keys() and len(h0) == 3
    for k in h0:
        np.testing.assert_allclose(h1[k].R, Rg @ h0[k].R, atol=1e-8)
        np.testing.assert_allclose(h1[k].t, Rg @ h0[k].t, atol=1e-8)
        assert h1[k].score == pytest.approx(h0[k].score)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA not available")
def test_cuda_matches_cpu():
    rng = np.random.default_rng(9)
    scene = make_scene(rng)
    scene["kp_ofst"] = scene["kp_ofst"] + rng.normal(0, 0.01, scene["kp_ofst"].shape)
    args = [torch.tensor(scene[k]) for k in ("points", "labels", "kp_ofst", "ctr_ofst")]
    cpu = poses_from_outputs(*args, scene["kp_model"], scene["cls_to_obj"])
    gpu = poses_from_outputs(*[a.cuda() for a in args], scene["kp_model"], scene["cls_to_obj"])
    for hc, hg in zip(cpu, gpu, strict=True):
        assert hc.obj_id == hg.obj_id and isinstance(hg.R, np.ndarray)
        np.testing.assert_allclose(hg.R, hc.R, atol=1e-8)
        np.testing.assert_allclose(hg.t, hc.t, atol=1e-8)


def test_min_points_and_unknown_classes():
    scene = make_scene(np.random.default_rng(3))
    labels = scene["labels"].copy()
    few = np.flatnonzero(labels == 2)
    labels[few[5:]] = 0  # class 2 keeps 5 points
    labels[np.flatnonzero(labels == 0)[:30]] = 9  # class 9 is not a model class
    scene["labels"] = labels
    ids = [h.obj_id for h in run(scene, min_points=10)]
    assert ids == [scene["cls_to_obj"][1], scene["cls_to_obj"][3]]
    assert len(run(scene, min_points=5)) == 3
    scene["labels"] = np.zeros_like(labels)
    assert run(scene) == []


def test_non_finite_outputs_do_not_break_the_frame():
    scene = make_scene(np.random.default_rng(10))
    scene["kp_ofst"][:, ::5] = np.nan  # a diverged network on some points
    scene["ctr_ofst"][:, scene["labels"] == 2] = np.inf  # and on all centre votes of class 2
    hyps = {h.obj_id: h for h in run(scene)}
    assert len(hyps) == 3
    for c in (1, 2, 3):  # class 2 is fitted on its 8 keypoints alone
        R, t = scene["gt"][scene["cls_to_obj"][c]]
        np.testing.assert_allclose(hyps[scene["cls_to_obj"][c]].R, R, atol=1e-6)
    assert hyps[scene["cls_to_obj"][2]].score == 0.0
    assert all(np.isfinite(h.R).all() and np.isfinite(h.t).all() for h in hyps.values())


def test_score_uses_segmentation_probabilities():
    scene = make_scene(np.random.default_rng(4))
    probs = np.where(scene["labels"] == 1, 0.5, 0.9)
    hyps = {h.obj_id: h for h in run(scene, seg_probs=torch.tensor(probs))}
    assert hyps[scene["cls_to_obj"][1]].score == pytest.approx(0.5)
    assert hyps[scene["cls_to_obj"][2]].score == pytest.approx(0.9)


def test_icp_refines_a_noisy_pose():
    rng = np.random.default_rng(5)
    scene = make_scene(rng, n_per=400)
    scene["kp_ofst"] = scene["kp_ofst"] + rng.normal(0, 0.02, scene["kp_ofst"].shape)
    scene["ctr_ofst"] = scene["ctr_ofst"] + rng.normal(0, 0.02, scene["ctr_ofst"].shape)
    plain = run(scene)
    refined = run(scene, icp=True, model_points=scene["model_pts"], icp_max_corr_dist=0.03)
    rot0, trans0 = pose_errors(plain, scene["gt"])
    rot1, trans1 = pose_errors(refined, scene["gt"])
    assert rot1 < rot0 / 2 and trans1 < trans0 / 2
    assert [h.score for h in plain] == [h.score for h in refined]


def test_oracle_through_a_batch_and_network_path():
    rng = np.random.default_rng(6)
    scenes = [make_scene(rng), make_scene(rng)]
    batch = {
        k: torch.tensor(np.stack([s[k] for s in scenes]))
        for k in ("points", "labels", "kp_ofst", "ctr_ofst")
    }
    batch["gt"] = [s["gt"] for s in scenes]
    kp_model, cls_to_obj = scenes[0]["kp_model"], scenes[0]["cls_to_obj"]
    # Different scenes share class ids but not keypoints: use each scene's model (same ids).
    for b, scene in enumerate(scenes):
        args = oracle_outputs({k: v[b] for k, v in batch.items()})
        hyps = poses_from_outputs(kp_model=scene["kp_model"], cls_to_obj=cls_to_obj, **args)
        rot, trans = pose_errors(hyps, scene["gt"])
        assert rot < 1e-9 and trans < 1e-9
    # Batch helper, oracle and network outputs (one-hot logits) give the same poses.
    by_oracle = poses_for_batch(batch, None, kp_model, cls_to_obj, oracle=True)
    logits = torch.nn.functional.one_hot(batch["labels"], 4).permute(0, 2, 1).double() * 30
    outputs = {"seg_logits": logits, "kp_ofst": batch["kp_ofst"], "ctr_ofst": batch["ctr_ofst"]}
    by_net = poses_for_batch(batch, outputs, kp_model, cls_to_obj)
    assert len(by_oracle) == len(by_net) == 2
    for ho, hn in zip(by_oracle[0], by_net[0], strict=True):
        assert ho.obj_id == hn.obj_id
        np.testing.assert_allclose(ho.R, hn.R, atol=1e-12)
        assert hn.score == pytest.approx(1.0, abs=1e-9)
    with pytest.raises(So3poseError, match="targets"):
        oracle_outputs({"points": batch["points"][0]})


def test_labels_from_logits():
    logits = torch.randn(2, 4, 50)
    labels, probs = labels_from_logits(logits)
    ref = torch.softmax(logits, dim=1)
    assert torch.equal(labels, ref.argmax(1))
    assert torch.allclose(probs, ref.max(1).values)


def test_keypoint_models_put_the_centre_last():
    kps = {
        3: dict(kp=np.ones((N_KP, 3)), ctr=np.full(3, 2.0)),
        8: dict(kp=np.zeros((N_KP, 3)), ctr=np.zeros(3)),
    }
    kp_model, cls_to_obj = keypoint_models(kps, [8, 3])
    assert cls_to_obj == {1: 8, 2: 3}
    assert kp_model[2].shape == (N_KP + 1, 3) and np.all(kp_model[2][-1] == 2.0)
    with pytest.raises(So3poseError, match="object 4"):
        keypoint_models(kps, [4])


def test_bad_shapes_raise():
    scene = make_scene(np.random.default_rng(7), n_obj=1)
    with pytest.raises(So3poseError, match="kp_ofst"):
        poses_from_outputs(
            scene["points"], scene["labels"], scene["kp_ofst"][:, :-1], scene["ctr_ofst"],
            scene["kp_model"], scene["cls_to_obj"],
        )  # fmt: skip
    with pytest.raises(So3poseError, match="labels"):
        poses_from_outputs(
            scene["points"], scene["labels"][:-1], scene["kp_ofst"], scene["ctr_ofst"],
            scene["kp_model"], scene["cls_to_obj"],
        )  # fmt: skip
    with pytest.raises(So3poseError, match="kp_model"):
        bad_model = {1: scene["kp_model"][1][:-1]}
        poses_from_outputs(
            scene["points"], scene["labels"], scene["kp_ofst"], scene["ctr_ofst"],
            bad_model, scene["cls_to_obj"],
        )  # fmt: skip


def test_oracle_scores_perfectly_on_a_rendered_split_with_occlusion(tmp_path):
    """Render a small test split (occluding objects), feed the GT targets through the oracle."""
    try:
        from so3pose.data import bop
        from so3pose.data.bop_images import BopSplit
        from so3pose.data.dataset import PoseDataset, collate
        from so3pose.data.synth import SynthConfig, synthesize
        from so3pose.keypoints import load_or_compute_keypoints
        from so3pose.scoring import score_estimates
    except ImportError as e:  # pragma: no cover - only while the data/scoring modules are absent
        pytest.skip(f"oracle test needs the synth, dataset and scoring modules: {e}")
    h, w = 240, 320
    cfg = SynthConfig(split="test", n_images=10, height=h, width=w, objects_per_image=(3, 4),
                      seed=5)  # fmt: skip
    root = synthesize("demo", tmp_path / "ds", cfg, progress=False)
    split = BopSplit(root, "test")
    obj_ids = split.obj_ids
    keypoints = load_or_compute_keypoints(root / "models", obj_ids)
    kp_model, cls_to_obj = keypoint_models(keypoints, obj_ids)
    # Every valid pixel (n_points = H * W): small, far, occluded objects keep all their points.
    dataset = PoseDataset([split], obj_ids, keypoints, n_points=h * w)
    estimates, visib = [], []
    for i in range(len(dataset)):
        batch = collate([dataset[i]])
        assert batch["batch_size"] == 1
        sid, iid = int(batch["scene_id"][0]), int(batch["im_id"][0])
        for hyp in poses_for_batch(batch, None, kp_model, cls_to_obj, oracle=True)[0]:
            estimates.append(bop.PoseEstimate(sid, iid, hyp.obj_id, hyp.score, hyp.R, hyp.t, -1.0))
    for sid in bop.scene_ids(root, "test"):
        info = bop.load_scene_gt_info(bop.scene_dir(root, "test", sid) / "scene_gt_info.json")
        visib += [g["visib_fract"] for im in info.values() for g in im]
    assert min(visib) < 0.9  # the split does have occlusion
    report = score_estimates(root, "test", estimates)
    assert sum(r["n"] for r in report["per_object"].values()) >= 25
    assert report["all"]["add_s_01d"] >= 99.9
    assert report["bop19"]["AR_MSSD"] > 0.999


def test_dense_labels_match_brute_force():
    rng = np.random.default_rng(0)
    K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
    depth = rng.uniform(0.5, 0.6, (24, 32))
    depth[rng.random(depth.shape) < 0.2] = 0.0
    from so3pose.geometry.camera import backproject_depth

    dense_ref, _ = backproject_depth(depth, K)
    left = np.flatnonzero(dense_ref[:, 0] < -0.05)  # labelled points on the left only
    pts = dense_ref[rng.choice(left, 40, replace=False)] + rng.normal(0, 0.005, (40, 3))
    labels = rng.integers(0, 3, 40)
    dense, lab = dense_labels(pts, labels, depth, K)
    np.testing.assert_allclose(dense, dense_ref)
    d = np.linalg.norm(dense[:, None] - pts[None], axis=-1)
    far = d.min(1) > DENSE_LABEL_DIST
    assert far.sum() > 50 and (~far).sum() > 50  # both cases are exercised
    want = np.where(far, 0, labels[d.argmin(1)])
    np.testing.assert_array_equal(lab, want)
    # background pixels (the plane the sampling left out) are 0 whatever is near them
    background = np.zeros(depth.shape, bool)
    background[:, : depth.shape[1] // 2] = True
    _, lab_bg = dense_labels(pts, labels, depth, K, background=background)
    pix = np.flatnonzero(depth > 0)
    on_bg = background.reshape(-1)[pix]
    assert (want[on_bg] > 0).sum() > 20  # labelled without the mask
    np.testing.assert_array_equal(lab_bg, np.where(on_bg, 0, want))


def test_search_fixes_wrong_rotations_that_icp_keeps():
    rng = np.random.default_rng(3)
    scene = make_scene(rng, n_per=400, n_bg=0)
    # Votes of a network that got every centre right and every rotation wrong by 120 degrees.
    from so3pose.geometry import rotvec_to_rotmat

    wrong = rotvec_to_rotmat(np.deg2rad(120) * np.array([0.0, 0.6, 0.8]))
    pts = scene["points"]
    for c, obj_id in scene["cls_to_obj"].items():
        R, t = scene["gt"][obj_id]
        sel = scene["labels"] == c
        kp_cam = scene["kp_model"][c] @ (R @ wrong).T + t
        scene["kp_ofst"][:, sel] = pts[None, sel] - kp_cam[:N_KP, None]

    def adds(hyps):  # symmetry-blind error: mean distance to the nearest posed model point
        from scipy.spatial import cKDTree

        worst = 0.0
        for h in hyps:
            m = scene["model_pts"][h.obj_id]
            R, t = scene["gt"][h.obj_id]
            d, _ = cKDTree(m @ h.R.T + h.t).query(m @ R.T + t)
            worst = max(worst, float(d.mean()))
        return worst

    kw = dict(model_points=scene["model_pts"], icp_max_corr_dist=0.03)
    plain, searched = adds(run(scene, icp=True, **kw)), adds(run(scene, search=True, **kw))
    assert searched < 0.004 and searched < plain / 2  # measured: 0.0063 -> 0.0026


def _two_touching_objects():
    """Depth image (120, 160) of two touching solids and each valid pixel's true owner.

    Returns meshes {1: box with an off-centre rod (asymmetric), 2: box}, GT poses, depth (m),
    K, the valid pixels' points (M, 3) and their owners (M,)."""
    import trimesh

    from so3pose.geometry import rotvec_to_rotmat
    from so3pose.geometry.camera import backproject_depth

    K = np.array([[300.0, 0.0, 80.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]])
    H, W = 120, 160
    rod = trimesh.creation.cylinder(radius=0.012, height=0.08)
    rod.apply_translation([0.03, 0.02, 0.05])
    meshes = {
        1: trimesh.util.concatenate([trimesh.creation.box(extents=[0.10, 0.06, 0.04]), rod]),
        2: trimesh.creation.box(extents=[0.05, 0.08, 0.07]),
    }
    gt = {
        1: (rotvec_to_rotmat(np.array([2.5, 0.4, 0.3])), np.array([-0.045, 0.0, 0.45])),
        2: (rotvec_to_rotmat(np.array([0.3, -0.5, 0.2])), np.array([0.05, 0.01, 0.46])),
    }
    v, u = np.mgrid[0:H, 0:W]
    dirs = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1],
                     np.ones_like(u, dtype=float)], -1).reshape(-1, 3)  # fmt: skip
    depth, owner = np.full(H * W, np.inf), np.zeros(H * W, dtype=np.int64)
    for obj, mesh in meshes.items():
        posed = mesh.copy()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = gt[obj]
        posed.apply_transform(T)
        loc, ray, _ = posed.ray.intersects_location(np.zeros_like(dirs), dirs, multiple_hits=False)
        closer = loc[:, 2] < depth[ray]
        depth[ray[closer]], owner[ray[closer]] = loc[closer, 2], obj
    depth[~np.isfinite(depth)] = 0.0
    depth = depth.reshape(H, W)
    points, pix = backproject_depth(depth, K)
    return meshes, gt, depth, K, points, owner[pix]


def test_scene_consistency_releases_a_segmentation_bleed_at_a_contact():
    import trimesh

    meshes, gt, depth, K, points, owner = _two_touching_objects()
    assert (owner == 1).sum() > 2000 and (owner == 2).sum() > 2000
    # A segmentation that gives object 1 the 35 % of object 2's pixels nearest to it.
    labels = owner.copy()
    pix2 = np.flatnonzero(owner == 2)
    d = np.linalg.norm(points[pix2][:, None] - points[owner == 1][None, ::5], axis=-1).min(1)
    labels[pix2[np.argsort(d)[: int(0.35 * len(pix2))]]] = 1
    model_pts = {
        o: np.asarray(trimesh.sample.sample_surface_even(m, 800, seed=0)[0])
        for o, m in meshes.items()
    }
    kp_model = {o: np.concatenate([model_pts[o][:N_KP], np.zeros((1, 3))]) for o in meshes}
    # Votes from the true poses: the first estimates are right, the bleed is the only error.
    kp_ofst, ctr_ofst = np.zeros((N_KP, len(points), 3)), np.zeros((1, len(points), 3))
    for o, (R, t) in gt.items():
        kp, s = kp_model[o] @ R.T + t, labels == o
        kp_ofst[:, s], ctr_ofst[0, s] = points[None, s] - kp[:N_KP, None], points[s] - kp[N_KP]

    def errors(scene_consistency):
        hyps = poses_from_outputs(
            points, labels, kp_ofst, ctr_ofst, kp_model, {1: 1, 2: 2}, model_points=model_pts,
            search=True, depth=depth, K_depth=K, scene_consistency=scene_consistency,
        )  # fmt: skip
        return {h.obj_id: np.degrees(geodesic_angle(h.R, gt[h.obj_id][0])) for h in hyps}

    without, with_ = errors(False), errors(True)
    # measured: object 1 14.6 -> 5.3 deg; object 2 0.11 deg both ways
    assert without[1] > 10.0 and with_[1] < without[1] / 2
    assert with_[2] < 0.5 and without[2] < 0.5


def test_nearest_labels_match_brute_force_with_and_without_a_tree():
    from scipy.spatial import cKDTree

    from so3pose.pose import nearest_labels

    rng = np.random.default_rng(3)
    points = rng.uniform(-0.1, 0.1, (200, 3))
    labels = rng.integers(0, 4, 200)
    query = rng.uniform(-0.12, 0.12, (500, 3))
    d = np.linalg.norm(query[:, None] - points[None], axis=-1)
    want = np.where(d.min(1) <= 0.01, labels[d.argmin(1)], 0)
    np.testing.assert_array_equal(nearest_labels(query, points, labels, 0.01), want)
    tree = cKDTree(points)
    np.testing.assert_array_equal(nearest_labels(query, points, labels, 0.01, tree), want)
    assert nearest_labels(query[:0], points, labels).shape == (0,)
    assert not nearest_labels(query, points[:0], labels[:0]).any()
