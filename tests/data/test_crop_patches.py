"""Foreign surface patches on training crops (so3pose.data.crop_patches)."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from so3pose.data.crop_patches import attach_foreign_patches, random_rotations


def crops(B=6, N=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = 0.03 * torch.randn(B, N, 3, generator=g, dtype=torch.float64)
    p = p - p.mean(1, keepdim=True)
    n = torch.nn.functional.normalize(
        torch.randn(B, N, 3, generator=g, dtype=torch.float64), dim=-1
    )
    rgb = torch.rand(B, N, 3, generator=g, dtype=torch.float64)
    fg = (torch.rand(B, N, generator=g) < 0.9).double()
    kp = 0.05 * torch.randn(B, 9, 3, generator=g, dtype=torch.float64)
    return p, n, rgb, fg, kp


def test_random_rotations_are_rotations_and_spread_like_haar():
    R = random_rotations(20000, torch.Generator().manual_seed(1), torch.float64).numpy()
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # Haar: the rotation angle has density (1 - cos a) / pi; its mean is pi/2 + 2/pi
    angle = Rotation.from_matrix(R).magnitude()
    assert abs(angle.mean() - (np.pi / 2 + 2 / np.pi)) < 0.02  # sd of the mean ~0.005


def test_zero_rate_returns_the_inputs_and_draws_nothing():
    x = crops()
    g = torch.Generator().manual_seed(3)
    state = g.get_state()
    out = attach_foreign_patches(*x, 0.0, g)
    assert all(a is b for a, b in zip(out, x, strict=True))
    assert torch.equal(g.get_state(), state)


def test_patch_is_a_rigid_piece_of_another_crop_and_own_offsets_are_kept():
    p, n, rgb, fg, kp = crops()
    before = [t.clone() for t in (p, n, rgb, fg, kp)]
    P, Nn, RGB, FG, KP = attach_foreign_patches(
        p, n, rgb, fg, kp, 1.0, torch.Generator().manual_seed(4)
    )
    inputs = (p, n, rgb, fg, kp)
    assert all(torch.equal(a, b) for a, b in zip(before, inputs, strict=True))  # not modified
    B, N, _ = p.shape
    for b in range(B):
        assert torch.allclose(P[b].mean(0), torch.zeros(3, dtype=P.dtype), atol=1e-15)
        # the own points that stay: same offsets to the keypoints (the loss targets)
        own = (P[b][:, None] - KP[b][None]) - (p[b][:, None] - kp[b][None])
        same = (RGB[b] == rgb[b]).all(1) & (Nn[b] == n[b]).all(1)
        assert same.sum() >= N - round(0.4 * N)
        assert torch.allclose(own[same], torch.zeros_like(own[same]), atol=1e-15)
        new = ~same
        k = int(new.sum())
        assert round(0.1 * N) <= k <= round(0.4 * N)
        assert (FG[b][new] == 0).all() and torch.equal(FG[b][same], fg[b][same])
        # brute force: some other crop holds the patch's colours at its k points nearest to one
        # of them, and the patch's points are those points turned and moved rigidly
        found = False
        for d in range(B):
            if d == b:
                continue
            for seed in range(N):
                near = torch.argsort((p[d] - p[d, seed]).norm(dim=1))[:k]
                if not torch.equal(
                    torch.sort(rgb[d, near], 0).values, torch.sort(RGB[b][new], 0).values
                ):
                    continue
                order = [int(torch.nonzero((rgb[d, near] == c).all(1))[0]) for c in RGB[b][new]]
                src = p[d, near][order]
                dst = P[b][new]
                assert torch.allclose(torch.cdist(src, src), torch.cdist(dst, dst), atol=1e-12)
                found = True
                break
            if found:
                break
        assert found, f"crop {b}: the patch is no piece of another crop"


def test_patch_sits_against_the_crops_rim_not_inside_it():
    p, n, rgb, fg, kp = crops(B=8, N=128, seed=5)
    P, _, RGB, _, _ = attach_foreign_patches(
        p, n, rgb, fg, kp, 1.0, torch.Generator().manual_seed(6)
    )
    for b in range(8):
        new = (RGB[b] != rgb[b]).any(1)
        patch_mid, own = P[b][new].mean(0), P[b][~new]
        own_mid = own.mean(0)
        spread = (own - own_mid).norm(dim=1).mean()
        assert (patch_mid - own_mid).norm() > spread  # outside the crop's bulk


@pytest.mark.parametrize("p_rate", [0.3, 0.7])
def test_rate_of_changed_crops(p_rate):
    x = crops(B=400, N=16, seed=7)
    out = attach_foreign_patches(*x, p_rate, torch.Generator().manual_seed(8))
    changed = (out[2] != x[2]).any(-1).any(-1).double().mean().item()
    assert abs(changed - p_rate) < 0.08  # 400 crops: 3.5 sigma
