"""``so3pose.Estimator``: construction, from_checkpoint (folder or file), predict, errors."""

import numpy as np
import pytest
import torch

import so3pose
from so3pose.engine.checkpoint import save_checkpoint
from so3pose.errors import So3poseError
from so3pose.geometry import is_rotation_matrix
from so3pose.models import build_model
from so3pose.testing import TINY_MODEL

TINY = TINY_MODEL
OBJ_IDS = [3, 7]


def _frame():
    """A 48x64 frame: a tilted plane at ~0.5 m with a bump, and K."""
    H, W = 48, 64
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    v, u = np.mgrid[0:H, 0:W]
    depth = 0.5 + 0.002 * (u - 32) + 0.05 * np.exp(-((u - 32) ** 2 + (v - 24) ** 2) / 50.0)
    rgb = np.stack([u * 4, v * 5, np.full_like(u, 90)], -1).astype(np.uint8)
    return rgb, depth.astype(np.float32), K


def _checkpoint(path):
    torch.manual_seed(0)
    model = build_model("small", n_objects=len(OBJ_IDS), **TINY)
    rng = np.random.default_rng(0)
    kp = {str(o): torch.from_numpy(rng.normal(size=(9, 3)) * 0.03) for o in OBJ_IDS}
    pts = {str(o): torch.from_numpy(rng.normal(size=(100, 3)).astype(np.float32) * 0.03)
           for o in OBJ_IDS}  # fmt: skip
    from so3pose.engine.run_folder import model_config_dict

    save_checkpoint(path, model_config=model_config_dict(model), model=model.state_dict(),
                    obj_ids=OBJ_IDS, keypoints=kp, model_points=pts,
                    train_config={"n_points": 300, "seed": 0})  # fmt: skip
    return model


def test_from_checkpoint_file_and_folder_predict(tmp_path):
    run = tmp_path / "run"
    _checkpoint(run / "checkpoints" / "last.pt")
    est = so3pose.Estimator.from_checkpoint(run, device="cpu")
    assert est.obj_ids == OBJ_IDS and est.n_points == 300
    assert est.kp_model[1].shape == (9, 3)
    rgb, depth, K = _frame()
    poses = est.predict(rgb, depth, K)
    assert isinstance(poses, list)
    for obj_id, R, t, score in poses:
        assert obj_id in OBJ_IDS and is_rotation_matrix(R, atol=1e-6)
        assert t.shape == (3,) and 0.0 <= score <= 1.0
    searched = est.predict(rgb, depth, K, search=True)  # model-based search after the network
    assert [p[0] for p in searched] == [p[0] for p in poses]
    for _, R, _, _ in searched:
        assert is_rotation_matrix(R, atol=1e-6)
    assert "depth" in est.frame_batch(rgb, depth, K, with_depth=True)
    assert "depth" not in est.frame_batch(rgb, depth, K)
    again = so3pose.Estimator.from_checkpoint(run / "checkpoints" / "last.pt", device="cpu")
    poses2 = again.predict(rgb, depth, K)  # deterministic for the same seed
    assert [p[0] for p in poses] == [p[0] for p in poses2]
    for a, b in zip(poses, poses2, strict=True):
        assert np.allclose(a[1], b[1]) and np.allclose(a[2], b[2])


def test_frame_batch_matches_network_contract(tmp_path):
    _checkpoint(tmp_path / "c.pt")
    est = so3pose.Estimator.from_checkpoint(tmp_path / "c.pt", device="cpu")
    rgb, depth, K = _frame()
    b = est.frame_batch(rgb, depth, K)
    assert b["rgb"].shape == (1, 3, 48, 64) and float(b["rgb"].max()) <= 1.0
    assert b["points"].shape == (1, 300, 3) and b["pix_idx"].dtype == torch.int64
    # points are the back-projection of their pixels (ray through the pixel centre)
    pix = b["pix_idx"][0].numpy()
    u, v = pix % 64 + 0.5, pix // 64 + 0.5
    z = depth.reshape(-1)[pix]
    expect = np.stack([(u - 32) / 60 * z, (v - 24) / 60 * z, z], -1)
    assert np.allclose(b["points"][0].numpy(), expect, atol=1e-6)


def test_errors_are_one_line(tmp_path):
    with pytest.raises(So3poseError, match="not found"):
        so3pose.Estimator.from_checkpoint(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(So3poseError, match="without checkpoints"):
        so3pose.Estimator.from_checkpoint(tmp_path / "empty")
    (tmp_path / "bad.pt").write_bytes(b"PK\x03\x04 broken zip")
    with pytest.raises(So3poseError, match="corrupt"):
        so3pose.Estimator.from_checkpoint(tmp_path / "bad.pt")
    save_checkpoint(tmp_path / "untrained.pt", model={})
    with pytest.raises(So3poseError, match="lacks"):
        so3pose.Estimator.from_checkpoint(tmp_path / "untrained.pt")
    _checkpoint(tmp_path / "c.pt")
    est = so3pose.Estimator.from_checkpoint(tmp_path / "c.pt", device="cpu")
    rgb, depth, K = _frame()
    with pytest.raises(So3poseError, match="sizes must match"):
        est.predict(rgb[:, :60], depth, K)
    with pytest.raises(So3poseError, match="all zero"):
        est.predict(rgb, np.zeros_like(depth), K)


def test_max_depth_drops_the_far_depth_before_sampling(tmp_path):
    """The frame's far half (depth > 0.5 m, u > 32) gets no points with ``max_depth=0.5``; with
    a limit beyond every pixel the batch is the batch without one."""
    _checkpoint(tmp_path / "c.pt")
    est = so3pose.Estimator.from_checkpoint(tmp_path / "c.pt", device="cpu")
    rgb, depth, K = _frame()
    plain = est.frame_batch(rgb, depth, K, with_depth=True)
    assert (plain["points"][0, :, 2] > 0.5).float().mean() > 0.3
    est.max_depth = 0.5
    near = est.frame_batch(rgb, depth, K, with_depth=True)
    assert near["points"].shape == plain["points"].shape
    assert (near["points"][0, :, 2] <= 0.5).all()
    assert (near["depth"][0] <= 0.5).all()  # stage 2 and the search see the same depth
    est.max_depth = 10.0
    far = est.frame_batch(rgb, depth, K)
    assert torch.equal(far["points"], plain["points"])
    est.max_depth = -1.0
    with pytest.raises(So3poseError, match="--max-depth -1.0: must be a positive"):
        est.frame_batch(rgb, depth, K)


def test_frame_batch_carries_the_plane_it_sampled_off(tmp_path):
    """With depth and sampling off the plane, the batch names the plane's pixels (the tilted
    plane, not the bump), which no sampled point covers; without drop_plane it names none."""
    _checkpoint(tmp_path / "c.pt")
    est = so3pose.Estimator.from_checkpoint(tmp_path / "c.pt", device="cpu")
    rgb, depth, K = _frame()
    depth[12:36, 20:44] = 0.42  # a box 6-10 cm in front of the plane
    est.drop_plane = True
    b = est.frame_batch(rgb, depth, K, with_depth=True)
    mask = b["plane_mask"][0].numpy()
    assert mask.shape == depth.shape and 0.5 < mask.mean() < 0.99
    assert not mask[12:36, 20:44].any() and mask[:10].all()
    W = depth.shape[1]
    v, u = np.divmod(b["pix_idx"][0].numpy(), W)  # image_scale 1: the full-resolution pixels
    assert not mask[v, u].any()
    assert "plane_mask" not in est.frame_batch(rgb, depth, K)
    est.drop_plane = False
    assert not est.frame_batch(rgb, depth, K, with_depth=True)["plane_mask"].any()
