"""Tests of so3pose.stage2: object pixels, crops, votes written back, checkpoints."""

import numpy as np
import pytest
import torch

from so3pose.errors import So3poseError
from so3pose.geometry import backproject_pixels
from so3pose.geometry.transforms import transform_points
from so3pose.stage2 import (
    MIN_CROP_POINTS,
    CropStage,
    CropStages,
    load_crop_stage,
    pixel_stride,
    save_crop_stage,
    save_stage_part,
)

K = np.array([[300.0, 0.0, 80.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]])
H, W = 120, 160


def _scene():
    """Wall at 1 m with two boxes at 0.8 m; sampled points labelled 1 (left box), 2 (right)."""
    d = np.full((H, W), 1.0)
    d[40:80, 30:70] = 0.8
    d[40:80, 100:140] = 0.8
    d[0:3, :] = 0.0  # a few pixels without depth
    rng = np.random.default_rng(0)
    pix = rng.choice(np.flatnonzero(d > 0), 600, replace=False)
    pts = backproject_pixels(d, K, pix)
    v, u = np.divmod(pix, W)
    labels = np.where((d.reshape(-1)[pix] < 0.9) & (u < 80), 1, 0)
    labels = np.where((d.reshape(-1)[pix] < 0.9) & (u >= 80), 2, labels)
    return d, pts, labels


class _Exact(torch.nn.Module):
    """A 'crop network' that knows the object's pose: exact offsets to its keypoints.

    ``kp()`` returns the (B, K' + 1, 3) keypoints of the B crops of the call, each in its crop's
    centred frame."""

    def __init__(self, kp):
        super().__init__()
        self.kp = kp
        self.n_classes, self.n_out = 2, 4
        self.dummy = torch.nn.Parameter(torch.zeros(1))

    def forward(self, points, normals, rgb, cls):
        return points[:, None] - self.kp()[:, :, None]


def _stage(net, kp2):
    return CropStage(net, [11, 12], {11: kp2, 12: kp2}, 64)


def test_object_pixels_against_brute_force():
    d, pts, labels = _scene()
    stage = _stage(_Exact(lambda: None), np.zeros((4, 3)))
    centre, radius = np.array([-0.12, 0.0, 0.8]), 0.12
    got = stage.object_pixels(d, K, pts, labels, 1, centre, radius)
    expected = []
    for p in range(H * W):  # every pixel: valid, in the ball, nearest sample near enough is a 1
        z = d.reshape(-1)[p]
        if not z > 0:
            continue
        x = backproject_pixels(d, K, np.array([p]))[0]
        if np.linalg.norm(x - centre) > radius:
            continue
        dist = np.linalg.norm(pts - x, axis=1)
        if dist.min() <= stage.max_link and labels[np.argmin(dist)] == 1:
            expected.append(p)
    np.testing.assert_array_equal(got, np.array(expected))
    assert len(got) > 1000 and (np.divmod(got, W)[1] < 80).all()  # the left box only


def test_object_pixels_leave_out_the_plane_the_sampling_dropped():
    """Sampled points only on a box standing on a table (sampling off the plane): without the
    plane's mask the table around the box takes the box's label; with it, none of it does."""
    d = np.full((H, W), 1.0)  # the table, seen from above
    d[40:80, 30:70] = 0.98  # a 2 cm high box on it (the foot of any object)
    box = np.zeros((H, W), bool)
    box[40:80, 30:70] = True
    rng = np.random.default_rng(0)
    pix = rng.choice(np.flatnonzero(box), 300, replace=False)
    pts, labels = backproject_pixels(d, K, pix), np.ones(300, np.int64)
    stage = _stage(_Exact(lambda: None), np.zeros((4, 3)))
    centre, radius = pts.mean(0), 0.15
    with_table = stage.object_pixels(d, K, pts, labels, 1, centre, radius)
    assert (~box.reshape(-1)[with_table]).sum() > 100  # the table ring is taken as the box
    got = stage.object_pixels(d, K, pts, labels, 1, centre, radius, background=~box)
    assert box.reshape(-1)[got].all() and len(got) > 0.9 * box.sum()


def test_pixel_stride():
    assert pixel_stride(10_000, None) == 1 and pixel_stride(4096, 4096) == 1
    assert pixel_stride(4097, 4096) == 2 and pixel_stride(16_384, 4096) == 2
    assert pixel_stride(16_385, 4096) == 3 and pixel_stride(38_612, 4096) == 4


@pytest.mark.parametrize("max_pixels", [600, 1500])
def test_object_pixels_with_a_pixel_budget_are_the_full_set_on_a_grid(max_pixels):
    """A budget keeps the object's pixels on every s-th row and column of the ball's box: a
    subset of the full answer, on one grid of step s, with about 1/s^2 of its pixels."""
    d, pts, labels = _scene()
    stage = _stage(_Exact(lambda: None), np.zeros((4, 3)))
    centre, radius = np.array([-0.12, 0.0, 0.8]), 0.12
    full = stage.object_pixels(d, K, pts, labels, 1, centre, radius)
    got = stage.object_pixels(d, K, pts, labels, 1, centre, radius, max_pixels=max_pixels)
    v, u = np.divmod(got, W)
    s = int(np.diff(np.unique(v)).min())
    assert s == int(np.diff(np.unique(u)).min()) and s >= 2
    assert np.isin(got, full).all()
    assert len(np.unique(v % s)) == 1 and len(np.unique(u % s)) == 1
    on_grid = full[
        (np.divmod(full, W)[0] % s == v[0] % s) & (np.divmod(full, W)[1] % s == u[0] % s)
    ]
    np.testing.assert_array_equal(got, on_grid)
    assert 0.7 < len(got) * s * s / len(full) < 1.3
    box = stage.object_pixels(d, K, pts, labels, 1, centre, radius, max_pixels=H * W)
    np.testing.assert_array_equal(box, full)  # a budget above the box: every pixel


def test_refine_writes_exact_votes_for_stage_1_keypoints():
    """With exact crop offsets, every point of class 1 votes stage 1's keypoints exactly."""
    d, pts, labels = _scene()
    rng = np.random.default_rng(1)
    from so3pose.geometry import random_rotmat

    R = random_rotmat(rng=rng)
    t = np.array([-0.12, 0.0, 0.78])
    kp2 = rng.normal(0, 0.05, (4, 3))  # the crop stage's own keypoints (centre last)
    kp1 = np.r_[rng.normal(0, 0.05, (5, 3)), np.zeros((1, 3))]  # stage 1's: other ones
    holder = {"centres": []}
    kp_cam = transform_points(R, t, kp2)
    net = _Exact(lambda: torch.as_tensor(np.stack([kp_cam - c for c in holder["centres"]])).float())
    stage = _stage(net, kp2)
    orig_crop = stage._crop

    def crop(*a):
        out = orig_crop(*a)
        holder["centres"].append(out[4])
        return out

    stage._crop = crop
    n = len(pts)
    outputs = {
        "seg_logits": torch.nn.functional.one_hot(torch.as_tensor(labels), 3).T[None].float(),
        "kp_ofst": torch.zeros(1, 5, n, 3),
        "ctr_ofst": torch.as_tensor(pts - t)[None, None].float(),  # stage 1 centre votes: t
    }
    batch = {
        "depth": torch.as_tensor(d)[None].float(),
        "K_depth": torch.as_tensor(K)[None],
        "rgb": torch.zeros(1, 3, H, W),
        "points": torch.as_tensor(pts)[None].float(),
    }
    out = stage.refine(batch, outputs, {1: 11, 2: 12}, 1.0, {1: kp1, 2: kp1})
    on = labels == 1
    votes = pts[on][None] - out["kp_ofst"][0][:, on].double().numpy()
    expected = transform_points(R, t, kp1[:-1])
    np.testing.assert_allclose(votes, np.broadcast_to(expected[:, None], votes.shape), atol=1e-4)
    ctr = pts[on] - out["ctr_ofst"][0, 0, on].double().numpy()
    np.testing.assert_allclose(ctr, np.broadcast_to(t, ctr.shape), atol=1e-4)
    # points of other classes keep stage 1's outputs
    assert torch.equal(out["kp_ofst"][0][:, labels == 0], outputs["kp_ofst"][0][:, labels == 0])
    assert stage.n_crops == 2 and stage.n_skipped == 0


def test_draws_average_the_votes_of_every_draw_against_a_brute_force_reference():
    """``draws=3``: each sampled point's offsets are the mean over the draws of those its nearest
    crop point gives; the reference fits each crop point's pose with scipy's Kabsch."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    from so3pose.geometry import random_rotmat

    d, pts, labels = _scene()
    rng = np.random.default_rng(4)
    R, t = random_rotmat(rng=rng), np.array([-0.12, 0.0, 0.78])
    kp2 = rng.normal(0, 0.05, (4, 3))
    kp1 = np.r_[rng.normal(0, 0.05, (5, 3)), np.zeros((1, 3))]
    kp_cam = transform_points(R, t, kp2)
    drawn = []  # every _crop call: (centred points, pixels, colours, camera points, centre)

    class Noisy(_Exact):
        """Exact offsets plus a smooth error of up to 1 cm that depends on the point."""

        def forward(self, points, normals, rgb, cls):
            exact = points[:, None] - self.kp()[:, :, None]
            return exact + 0.01 * torch.sin(
                37.0 * points[:, None] + torch.arange(4.0)[:, None, None]
            )

    net = Noisy(lambda: torch.as_tensor(np.stack([kp_cam - c[4] for c in drawn])).float())
    stage = CropStage(net, [11, 12], {11: kp2, 12: kp2}, 64, draws=3)
    orig_crop = stage._crop
    stage._crop = lambda *a: drawn.append(orig_crop(*a)) or drawn[-1]
    n = len(pts)
    outputs = {
        "seg_logits": torch.nn.functional.one_hot(torch.as_tensor(labels), 3).T[None].float(),
        "kp_ofst": torch.zeros(1, 5, n, 3),
        "ctr_ofst": torch.as_tensor(pts - t)[None, None].float(),
    }
    batch = {
        "depth": torch.as_tensor(d)[None].float(),
        "K_depth": torch.as_tensor(K)[None],
        "rgb": torch.zeros(1, 3, H, W),
        "points": torch.as_tensor(pts)[None].float(),
    }
    centre_votes = np.where((labels == 2)[:, None], pts[labels == 2].mean(0), t)
    outputs["ctr_ofst"] = torch.as_tensor(pts - centre_votes)[None, None].float()
    out = stage.refine(batch, outputs, {1: 11, 2: 12}, 1.0, {1: kp1, 2: kp1})
    assert len(drawn) == 6 and stage.n_crops == 2
    sampled = batch["points"][0].double().numpy()  # as refine sees them (nearest-point ties)
    for c, draws in ((1, drawn[:3]), (2, drawn[3:])):
        on = np.flatnonzero(labels == c)
        expected = np.zeros((6, len(on), 3))
        for crop_pts, _, _, p_cam, centre in draws:
            off = (
                crop_pts[:, None]
                - (kp_cam - centre)[None]
                + 0.01 * np.sin(37.0 * crop_pts[:, None] + np.arange(4.0)[:, None])
            )
            votes = p_cam[:, None] - off  # (n, 4, 3) each crop point's votes for kp2
            near = cKDTree(p_cam).query(sampled[on])[1]
            for m, j in enumerate(near):
                v = votes[j]
                rot, _ = Rotation.align_vectors(v - v.mean(0), kp2 - kp2.mean(0))
                pose_kp1 = rot.apply(kp1 - kp2.mean(0)) + v.mean(0)
                expected[:, m] += (sampled[on][m] - pose_kp1) / 3
        got = torch.cat([out["kp_ofst"][0][:, on], out["ctr_ofst"][0][:, on]]).double().numpy()
        np.testing.assert_allclose(got, expected, atol=2e-5)
    # one draw is not their mean: the test can tell the two apart
    one = CropStage(Noisy(net.kp), [11, 12], {11: kp2, 12: kp2}, 64)
    drawn.clear()
    one._crop = lambda *a: drawn.append(orig_crop(*a)) or drawn[-1]
    single = one.refine(batch, outputs, {1: 11, 2: 12}, 1.0, {1: kp1, 2: kp1})
    assert (single["kp_ofst"] - out["kp_ofst"]).abs().max() > 1e-3
    with pytest.raises(So3poseError, match="draws"):
        CropStage(net, [11, 12], {11: kp2, 12: kp2}, 64, draws=0)


def test_too_few_pixels_keep_stage_1_and_are_counted():
    d, pts, labels = _scene()
    labels = labels.copy()
    far = np.flatnonzero(labels == 0)[:2]
    labels[far] = 2  # class 2 is now two stray wall points
    labels[labels == 2] = 0
    labels[far] = 2
    stage = _stage(_Exact(lambda: torch.zeros(1, 4, 3)), np.zeros((4, 3)))
    n = len(pts)
    outputs = {
        "seg_logits": torch.nn.functional.one_hot(torch.as_tensor(labels), 3).T[None].float(),
        "kp_ofst": torch.randn(1, 5, n, 3),
        "ctr_ofst": torch.zeros(1, 1, n, 3),
    }
    batch = {
        "depth": torch.as_tensor(d)[None].float(),
        "K_depth": torch.as_tensor(K)[None],
        "rgb": torch.zeros(1, 3, H, W),
        "points": torch.as_tensor(pts)[None].float(),
    }
    kp1 = np.zeros((6, 3))
    kp1[0, 0] = 0.001  # a radius of 1.15 mm: fewer than MIN_CROP_POINTS pixels
    out = stage.refine(batch, outputs, {1: 11, 2: 12}, 1.0, {1: kp1, 2: kp1})
    assert stage.n_skipped == 2 and stage.n_crops == 0 and MIN_CROP_POINTS > 2
    assert torch.equal(out["kp_ofst"], outputs["kp_ofst"])
    with pytest.raises(So3poseError, match="depth image"):
        stage.refine({"points": batch["points"]}, outputs, {1: 11}, 1.0, {1: kp1})


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    from so3pose.models.crop_nets import make_crop_net

    net = make_crop_net("vn", 2, 9)
    kp = {11: np.random.default_rng(0).normal(size=(9, 3)), 12: np.zeros((9, 3))}
    path = tmp_path / "s.stage2.pt"
    save_crop_stage(path, CropStage(net, [11, 12], kp, 128, "vn"))
    back = load_crop_stage(path, [11])
    assert back.obj_ids == [11, 12] and back.n_points == 128
    np.testing.assert_array_equal(back.keypoints[11], kp[11])
    for a, b in zip(net.state_dict().values(), back.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(So3poseError, match=r"trained for objects \[11, 12\], not for \[5\]"):
        load_crop_stage(path, [11, 5])
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(So3poseError, match="not a readable checkpoint"):
        load_crop_stage(tmp_path / "junk.pt")
    torch.save({"kind": "other"}, tmp_path / "other.pt")
    with pytest.raises(So3poseError, match="not a so3pose stage 2"):
        load_crop_stage(tmp_path / "other.pt")
    with pytest.raises(So3poseError, match="not found"):
        load_crop_stage(tmp_path / "missing.pt")


def _two_object_frame():
    d, pts, labels = _scene()
    n = len(pts)
    outputs = {
        "seg_logits": torch.nn.functional.one_hot(torch.as_tensor(labels), 3).T[None].float(),
        "kp_ofst": torch.zeros(1, 5, n, 3),
        "ctr_ofst": torch.as_tensor(pts - [0.0, 0.0, 0.8])[None, None].float(),
    }
    batch = {
        "depth": torch.as_tensor(d)[None].float(),
        "K_depth": torch.as_tensor(K)[None],
        "rgb": torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(0)),
        "points": torch.as_tensor(pts)[None].float(),
    }
    kp1 = np.r_[np.random.default_rng(2).normal(0, 0.03, (5, 3)), np.zeros((1, 3))]
    return labels, batch, outputs, {1: kp1, 2: kp1}


def _canon(n_classes, seed):
    from so3pose.models.crop_nets import make_crop_net

    torch.manual_seed(seed)
    return make_crop_net("canon", n_classes, 4)


def test_several_networks_each_object_to_the_one_trained_for_fewest():
    """A network for objects 11 and 12 and one for 12 alone: 12's points take the votes the
    second gives on its own, 11's those of the first (each run as a stage by itself)."""
    kp2 = np.random.default_rng(3).normal(0, 0.03, (4, 3))
    both, alone = _canon(2, 0), _canon(1, 1)
    labels, batch, outputs, kp1 = _two_object_frame()
    args = (batch, outputs, {1: 11, 2: 12}, 1.0, kp1)
    ref_both = CropStage(both, [11, 12], {11: kp2, 12: kp2}, 64).refine(*args)
    ref_alone = CropStage(alone, [12], {12: kp2}, 64).refine(*args)
    # the one-object network first: a stage that let every network refine all its objects
    # would have the two-object one overwrite object 12's votes after it
    stages = CropStages([CropStage(alone, [12], {12: kp2}, 64, name="twelve"),
                         CropStage(both, [11, 12], {11: kp2, 12: kp2}, 64)])  # fmt: skip
    assert [set(p.served) for p in stages.parts] == [{12}, {11}] and stages.obj_ids == [11, 12]
    out = stages.refine(*args)
    for key in ("kp_ofst", "ctr_ofst"):
        for cls, ref in ((1, ref_both), (2, ref_alone)):
            on = torch.as_tensor(labels == cls)  # (one crop per network pass here, two there)
            torch.testing.assert_close(out[key][0][:, on], ref[key][0][:, on], rtol=0, atol=1e-6)
        assert not torch.equal(ref_both[key][0][:, labels == 2], ref_alone[key][0][:, labels == 2])
    assert stages.n_crops == 2
    stages.draws = 3
    assert [p.draws for p in stages.parts] == [3, 3]


def test_ties_go_to_the_later_network_and_names_must_differ():
    kp = {11: np.zeros((4, 3)), 12: np.zeros((4, 3))}
    first, second = (CropStage(_canon(2, s), [11, 12], kp, 64, name=n)
                     for s, n in ((0, "a"), (1, "b")))  # fmt: skip
    assert [set(p.served) for p in CropStages([first, second]).parts] == [set(), {11, 12}]
    with pytest.raises(So3poseError, match="distinct names"):
        CropStages([first, CropStage(_canon(2, 2), [11, 12], kp, 64, name="a")])


def test_stage_parts_are_saved_merged_and_loaded(tmp_path):
    kp = {o: np.random.default_rng(o).normal(size=(4, 3)) for o in (11, 12)}
    path = tmp_path / "stage2.pt"
    save_crop_stage(path, CropStage(_canon(2, 0), [11, 12], kp, 64, "canon"))
    assert isinstance(load_crop_stage(path), CropStage)
    save_stage_part(path, CropStage(_canon(1, 1), [12], {12: kp[12]}, 64, "canon", name="twelve"))
    newer = _canon(1, 2)
    save_stage_part(path, CropStage(newer, [12], {12: kp[12]}, 64, "canon", name="twelve"))
    back = load_crop_stage(path, [11, 12])
    assert isinstance(back, CropStages) and [p.name for p in back.parts] == ["main", "twelve"]
    assert back.source == path and [set(p.served) for p in back.parts] == [{11}, {12}]
    for a, b in zip(newer.state_dict().values(), back.parts[1].net.state_dict().values(),
                    strict=True):  # fmt: skip
        assert torch.equal(a, b)
    with pytest.raises(So3poseError, match=r"trained for objects \[11, 12\], not for \[5\]"):
        load_crop_stage(path, [5, 11])


def test_a_stage_file_of_one_flat_network_still_loads(tmp_path):
    """Files written before stage-2 files held parts: the network's fields at the top level."""
    net = _canon(2, 0)
    kp = {11: np.zeros((4, 3)), 12: np.ones((4, 3))}
    flat = {"kind": "so3pose-crop-stage", "candidate": "canon", "net": net.state_dict(),
            "obj_ids": [11, 12], "keypoints": {str(o): torch.as_tensor(k) for o, k in kp.items()},
            "n_points": 64, "n_classes": 2, "n_out": 4}  # fmt: skip
    torch.save(flat, tmp_path / "old.pt")
    back = load_crop_stage(tmp_path / "old.pt", [11])
    assert isinstance(back, CropStage) and back.name == "main" and back.obj_ids == [11, 12]
    np.testing.assert_array_equal(back.keypoints[12], kp[12])


def test_the_stage_runs_torch_on_one_thread_and_restores_the_count(monkeypatch):
    """On the CPU the crop network sees one torch thread; the caller's count comes back after,
    also when the stage raises; the votes are those of the stage run on the caller's threads."""
    import contextlib

    import so3pose.stage2 as stage2_module
    from so3pose.blas import torch_threads

    seen = []

    class _Counting(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, *args):
            seen.append(torch.get_num_threads())
            return self.net(*args)

    kp2 = np.random.default_rng(3).normal(0, 0.03, (4, 3))
    labels, batch, outputs, kp1 = _two_object_frame()
    args = (batch, outputs, {1: 11, 2: 12}, 1.0, kp1)
    stage = CropStage(_Counting(_canon(2, 0)), [11, 12], {11: kp2, 12: kp2}, 64)
    kept = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        out = stage.refine(*args)
        assert seen == [1] and torch.get_num_threads() == 2
        monkeypatch.setattr(stage2_module, "torch_threads", lambda n: contextlib.nullcontext())
        ref = stage.refine(*args)
        assert seen == [1, 2]
        for key in ("kp_ofst", "ctr_ofst"):
            torch.testing.assert_close(out[key], ref[key], rtol=0, atol=1e-6)
        monkeypatch.undo()
        with pytest.raises(So3poseError, match="depth"):
            stage.refine({k: v for k, v in batch.items() if k != "depth"}, *args[1:])
        with pytest.raises(RuntimeError, match="inside"), torch_threads(1):
            assert torch.get_num_threads() == 1
            raise RuntimeError("inside")
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(kept)
