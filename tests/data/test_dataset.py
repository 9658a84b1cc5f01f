"""Tests of so3pose.data.dataset: PoseDataset and collate (the Batch dict of the model contract)."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bop_fixture import write_tiny_bop  # noqa: E402

from so3pose.data.bop_images import BopSplit  # noqa: E402
from so3pose.data.dataset import PoseDataset, collate  # noqa: E402
from so3pose.errors import So3poseError  # noqa: E402
from so3pose.keypoints import load_or_compute_keypoints  # noqa: E402

N = 256


@pytest.fixture
def tiny(tmp_path):
    return write_tiny_bop(tmp_path / "ds", n_images=3)


@pytest.fixture
def kps(tiny):
    return load_or_compute_keypoints(tiny.root / "models", [1, 2, 5], n_keypoints=8)


def make(tiny, kps, obj_ids=(1, 2), **kw):
    return PoseDataset([BopSplit(tiny.root, "test")], list(obj_ids), kps, N, **kw)


def test_batch_dict_matches_contract(tiny, kps):
    ds = make(tiny, kps)
    assert len(ds) == 3
    batch = collate([ds[0], ds[1]])
    B, H, W = 2, 96, 128
    expect = {
        "rgb": ((B, 3, H, W), torch.float32),
        "points": ((B, N, 3), torch.float32),
        "normals": ((B, N, 3), torch.float32),
        "pix_idx": ((B, N), torch.int64),
        "labels": ((B, N), torch.int64),
        "kp_ofst": ((B, 8, N, 3), torch.float32),
        "ctr_ofst": ((B, 1, N, 3), torch.float32),
        "K": ((B, 3, 3), torch.float64),
        "scene_id": ((B,), torch.int64),
        "im_id": ((B,), torch.int64),
    }
    for key, (shape, dtype) in expect.items():
        assert tuple(batch[key].shape) == shape, key
        assert batch[key].dtype == dtype, key
    assert batch["n_skipped"] == 0 and batch["batch_size"] == 2
    assert 0 <= batch["rgb"].min() and batch["rgb"].max() <= 1
    assert batch["im_id"].tolist() == [0, 1]
    assert [[g.obj_id for g in gts] for gts in batch["gt"]] == [[1, 2, 5], [2, 1]]
    assert int(batch["pix_idx"].max()) < H * W
    np.testing.assert_allclose(batch["K"][0].numpy(), tiny.K)
    # Points are in the camera frame, not centred.
    assert float(batch["points"][..., 2].min()) > 0.3


def test_votes_rebuilt_from_batch_targets(tiny, kps):
    ds = make(tiny, kps, obj_ids=(1, 2, 5))
    batch = collate([ds[i] for i in range(3)])
    for b in range(3):
        p = batch["points"][b].double()
        labels = batch["labels"][b]
        for inst in batch["gt"][b]:
            c = [1, 2, 5].index(inst.obj_id) + 1
            sel = labels == c
            assert sel.sum() > 0
            R, t = torch.from_numpy(inst.R), torch.from_numpy(inst.t)
            kp_gt = torch.from_numpy(kps[inst.obj_id]["kp"]) @ R.T + t
            votes = p[sel][None] - batch["kp_ofst"][b][:, sel].double()
            assert float((votes - kp_gt[:, None]).abs().max()) < 1e-6
            ctr_gt = R @ torch.from_numpy(kps[inst.obj_id]["ctr"]) + t
            ctr_votes = p[sel] - batch["ctr_ofst"][b][0, sel].double()
            assert float((ctr_votes - ctr_gt).abs().max()) < 1e-6
        assert float(batch["kp_ofst"][b][:, labels == 0].abs().max()) == 0.0


def test_labels_match_masks(tiny, kps):
    ds = make(tiny, kps, obj_ids=(2, 1))
    split = BopSplit(tiny.root, "test")
    for i in range(3):
        sample = ds[i]
        frame = split[i]
        pix = sample["pix_idx"].numpy()
        expected = np.zeros(N, dtype=np.int64)
        for inst in frame.instances:
            if inst.obj_id in (2, 1):
                expected[inst.mask_visib.reshape(-1)[pix]] = (2, 1).index(inst.obj_id) + 1
        np.testing.assert_array_equal(sample["labels"].numpy(), expected)


def test_deterministic_per_seed_and_epoch(tiny, kps):
    a, b = make(tiny, kps, seed=3), make(tiny, kps, seed=3)
    torch.testing.assert_close(a[1]["points"], b[1]["points"])
    b.set_epoch(1)
    assert not torch.equal(a[1]["points"], b[1]["points"])
    c = make(tiny, kps, seed=4)
    assert not torch.equal(a[1]["points"], c[1]["points"])


def test_bad_frames_are_counted_skips(tiny, kps):
    sdir = tiny.root / "test" / "000001"
    Image.fromarray(np.zeros((96, 128), np.uint16)).save(sdir / "depth" / "000000.png")
    raw = (sdir / "rgb" / "000001.png").read_bytes()
    (sdir / "rgb" / "000001.png").write_bytes(raw[:100])  # corrupt PNG
    ds = make(tiny, kps)
    assert ds[0] is None and ds[1] is None
    assert ds.n_skipped == 2
    assert "all zero" in ds.skipped[0][1] and "000001.png" in ds.skipped[1][1]
    assert "scene 1 image 0" in ds.skipped[0][0]
    batch = collate([ds[i] for i in range(3)])
    assert batch["n_skipped"] == 2 and batch["batch_size"] == 1
    assert batch["points"].shape == (1, N, 3)
    empty = collate([None, None])
    assert empty == {"n_skipped": 2, "batch_size": 0, "gt": []}


def test_too_few_points_is_a_skip(tiny, kps):
    path = tiny.root / "test" / "000001" / "depth" / "000002.png"
    depth = np.zeros((96, 128), np.uint16)
    depth[:3, :100] = 5000  # 300 valid pixels < 400
    Image.fromarray(depth).save(path)
    ds = make(tiny, kps)
    assert ds[2] is None and "300 valid" in ds.skipped[0][1]


def test_object_missing_from_models_is_an_error(tiny, kps):
    with pytest.raises(So3poseError, match="object 9"):
        make(tiny, kps, obj_ids=(1, 9))
    with pytest.raises(So3poseError, match="object 9"):
        load_or_compute_keypoints(tiny.root / "models", [9])


def test_image_scale_and_augment(tiny, kps):
    ds = make(tiny, kps, image_scale=0.5, augment=True)
    s = ds[0]
    assert s is not None
    assert tuple(s["rgb"].shape) == (3, 48, 64)
    assert int(s["pix_idx"].max()) < 48 * 64
    np.testing.assert_allclose(s["K"][:2].numpy(), 0.5 * tiny.K[:2])
    with pytest.raises(So3poseError):
        make(tiny, kps, augment=[True, False])  # one flag per split


def test_rgb_dropout_greys_the_colour_and_leaves_every_other_draw(tiny, kps):
    base = [make(tiny, kps, augment=True)[i] for i in range(3)]
    none = [make(tiny, kps, augment=True, rgb_dropout=0.0)[i] for i in range(3)]
    every = [make(tiny, kps, augment=True, rgb_dropout=1.0)[i] for i in range(3)]
    for b, n, e in zip(base, none, every, strict=True):
        torch.testing.assert_close(n["rgb"], b["rgb"])  # 0: exactly the augmented frame
        assert float(b["rgb"].std()) > 0.01
        assert float(e["rgb"].std()) < 1e-6  # flat grey
        torch.testing.assert_close(e["points"], b["points"])  # the depth side is untouched
        torch.testing.assert_close(e["kp_ofst"], b["kp_ofst"])
    # only augmented (training) splits are greyed
    torch.testing.assert_close(
        make(tiny, kps, rgb_dropout=1.0)[0]["rgb"], make(tiny, kps)[0]["rgb"]
    )
    half = make(tiny, kps, augment=True, rgb_dropout=0.5)
    flat = [float(half[i]["rgb"].std()) < 1e-6 for i in range(3) for half.epoch in range(6)]
    assert 0 < sum(flat) < len(flat)
    with pytest.raises(So3poseError, match="rgb_dropout"):
        make(tiny, kps, rgb_dropout=1.5)


def test_dataloader_with_workers(tiny, kps):
    ds = make(tiny, kps)
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=1, collate_fn=collate)
    batches = list(loader)
    assert [b["batch_size"] for b in batches] == [2, 1]
    torch.testing.assert_close(batches[0]["points"][1], ds[1]["points"])


def test_synth_masked_points_lie_on_the_mesh(tmp_path):
    """Rendered frames read back: masked points mapped to the object frame are on the mesh."""
    synth = pytest.importorskip("so3pose.data.synth")
    from scipy.spatial import cKDTree

    from so3pose.data import bop, sampling
    from so3pose.keypoints import sample_surface

    cfg = synth.SynthConfig(split="test", n_images=2, height=120, width=160,
                            objects_per_image=(2, 3), seed=0)  # fmt: skip
    out = synth.synthesize("demo", tmp_path / "synth", cfg, progress=False)
    split = BopSplit(out, "test")
    obj_ids = split.obj_ids
    kps = load_or_compute_keypoints(out / "models", obj_ids)
    rng = np.random.default_rng(0)
    n_checked = 0
    for i in range(len(split)):
        frame = split[i]
        s = sampling.sample_points(frame.depth, frame.K, 4000, rng)
        tg = sampling.build_targets(s["points"], s["pix_full"], frame.instances, obj_ids, kps)
        for j, inst in enumerate(frame.instances):
            sel = tg["inst_idx"] == j
            if sel.sum() < 10:
                continue
            model = bop.load_model(out / "models", inst.obj_id)
            # Distance to a dense surface sampling: an upper bound of the distance to the mesh.
            dense = sample_surface(model.vertices, model.faces, 300_000, seed=0)
            p_obj = (s["points"][sel] - inst.t) @ inst.R
            dist, _ = cKDTree(dense).query(p_obj)
            assert dist.mean() < 1e-3, (inst.obj_id, dist.mean())
            n_checked += 1
    assert n_checked >= 2


def test_oracle_poses_from_batch_targets_equal_gt(tiny, kps):
    """The targets feed the voting path (centre last in kp_model) and give back the GT poses."""
    pose = pytest.importorskip("so3pose.pose")
    from so3pose.geometry import geodesic_angle
    from so3pose.keypoints import keypoints_with_centre

    obj_ids = [1, 2, 5]
    ds = PoseDataset([BopSplit(tiny.root, "test")], obj_ids, kps, 4096)
    batch = collate([ds[i] for i in range(len(ds))])
    kp_model = {
        c + 1: torch.from_numpy(keypoints_with_centre(kps[o])) for c, o in enumerate(obj_ids)
    }
    cls_to_obj = {c + 1: o for c, o in enumerate(obj_ids)}
    results = pose.poses_for_batch(batch, None, kp_model, cls_to_obj, oracle=True)
    n = 0
    for b, hyps in enumerate(results):
        gt = {g.obj_id: g for g in batch["gt"][b]}
        assert sorted(h.obj_id for h in hyps) == sorted(gt)
        for h in hyps:
            g = gt[h.obj_id]
            assert float(geodesic_angle(np.asarray(h.R), g.R)) < 1e-5
            assert np.abs(np.asarray(h.t) - g.t).max() < 1e-6
            n += 1
    assert n == 8


def test_without_targets_no_mask_is_read(tiny, kps):
    import shutil

    with_masks = make(tiny, kps)
    loaded = [with_masks.load(i) for i in range(len(with_masks))]
    shutil.rmtree(tiny.root / "test" / "000001" / "mask_visib")
    split = BopSplit(tiny.root, "test", load_masks=False)
    assert split.missing_mask_dir() == tiny.root / "test" / "000001" / "mask_visib"
    assert BopSplit(tiny.root, "test", load_masks=True).missing_mask_dir() is not None
    plain = PoseDataset([split], [1, 2], kps, N, targets=False)
    for i, a in enumerate(loaded):
        b = plain.load(i)
        for key in ("rgb", "points", "normals", "pix_idx", "K"):
            assert torch.equal(a[key], b[key]), key
        assert [(g.obj_id, g.R.tolist(), g.t.tolist()) for g in a["gt"]] == [
            (g.obj_id, g.R.tolist(), g.t.tolist()) for g in b["gt"]
        ]
        assert a["labels"].any() and not b["labels"].any()
    with pytest.raises(So3poseError, match="mask file not found"):
        with_masks.load(0)
