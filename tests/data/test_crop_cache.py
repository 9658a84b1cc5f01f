"""Crop caches: every instance's crops written once, reused while the settings match, as tensors."""

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from bop_fixture import write_tiny_bop  # noqa: E402

from so3pose.data.bop_images import BopSplit  # noqa: E402
from so3pose.data.crop_cache import CropSet, build_crop_cache, cache_name, offset_targets  # noqa: E402

KP = {o: np.random.default_rng(o).normal(0, 0.03, (5, 3)) for o in (1, 2, 5)}


def test_cache_holds_every_instance_and_is_reused(tmp_path):
    tiny = write_tiny_bop(tmp_path / "ds", n_images=3)
    out = tmp_path / "c" / cache_name("test", 2, 1, 64)
    assert out.name == "crops_test_1px_2x64.npz"
    build_crop_cache(tiny.root, "test", KP, out, per_instance=2, seg_noise=1, store=64, seed=0)
    with np.load(out) as z:
        n_inst = sum(len(BopSplit(tiny.root, "test")[i].instances) for i in range(3))
        assert len(z["obj_id"]) + 2 * len(z["missing_obj"]) == 2 * n_inst  # 2 crops or none
        assert z["points"].shape[1:] == (64, 3) and z["kp"].shape[1:] == (5, 3)
    stamp = out.stat().st_mtime_ns
    build_crop_cache(tiny.root, "test", KP, out, per_instance=2, seg_noise=1, store=64, seed=0)
    assert out.stat().st_mtime_ns == stamp  # same settings: reused
    other = {**KP, 1: KP[1] + 0.01}
    build_crop_cache(tiny.root, "test", other, out, per_instance=2, seg_noise=1, store=64, seed=0)
    assert out.stat().st_mtime_ns != stamp  # other keypoints: cut again


def test_crop_set_keeps_the_objects_asked_for(tmp_path):
    tiny = write_tiny_bop(tmp_path / "ds", n_images=3)
    path = build_crop_cache(tiny.root, "test", KP, tmp_path / "c.npz", 1, 0, 48, seed=0)
    every = CropSet.load(path, [1, 2, 5])
    only = CropSet.load(path, [5, 2])
    assert set(only.obj_id) == {2, 5} and len(only) == int(np.isin(every.obj_id, [2, 5]).sum())
    assert torch.equal(only.cls, torch.as_tensor(np.searchsorted([2, 5], only.obj_id)))
    both = CropSet.concat([every, only])
    assert len(both) == len(every) + len(only) and torch.equal(both.points[len(every) :],
                                                               only.points)  # fmt: skip
    g = torch.Generator().manual_seed(0)
    p, n, rgb, fg, cls, kp = every.batch(torch.tensor([0, 1]), 16, g, jitter=True)
    assert p.shape == n.shape == rgb.shape == (2, 16, 3) and fg.shape == (2, 16)
    assert kp.shape == (2, 5, 3) and float(rgb.min()) >= 0 and float(rgb.max()) <= 1
    target = offset_targets(p, kp)
    assert torch.equal(target[:, 3, 7], p[:, 7] - kp[:, 3])
    first = every.batch(torch.tensor([0]), 16, None, jitter=True)[0]  # evaluation: stored order
    assert torch.equal(first[0], every.points[0, :16])
