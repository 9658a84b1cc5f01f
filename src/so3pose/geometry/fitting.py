"""Least-squares rigid fit between corresponding 3D point sets (weighted Kabsch / Umeyama).

Solves ``min_{R in SO(3), t} sum_i w_i ||R src_i + t - dst_i||^2`` in closed form: with the
weighted centroids ``mu_s``, ``mu_d`` and the cross-covariance ``C = sum_i w_i (dst_i - mu_d)
(src_i - mu_s)^T = U S V^T``, the optimum is ``R = U diag(1, 1, det(U V^T)) V^T`` (the
reflection fix: ``det R = +1`` always, also for planar, collinear or mirrored inputs) and
``t = mu_d - R mu_s``. Reference: Umeyama, "Least-squares estimation of transformation
parameters between two point patterns", TPAMI 1991 (without the scale).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from so3pose.errors import So3poseError
from so3pose.geometry.checks import check_shape

__all__ = ["fit_rigid"]


def fit_rigid(src: Any, dst: Any, weights: Any = None) -> tuple[Any, Any]:
    """Rigid transform (R, t) that best maps ``src`` onto ``dst``: ``dst_i ≈ R @ src_i + t``.

    Args:
        src: (*batch, N, 3) points in the source frame (e.g. model keypoints, object frame, m).
        dst: (*batch, N, 3) corresponding points in the target frame (e.g. voted keypoints,
            camera frame, m). Batch dims of ``src``, ``dst`` and ``weights`` broadcast, so one
            (N, 3) model set can be fitted against (B, N, 3) observations.
        weights: optional (*batch, N) non-negative weights (``None``: all 1). Points with
            weight 0 are ignored; at least one weight per batch element must be positive.

    Returns:
        R: (*batch, 3, 3) rotation matrices (det +1), and t: (*batch, 3) translations, so that
        ``x_dst = R @ x_src + t`` (for ``R_cam_obj, t_cam_obj`` pass object-frame ``src`` and
        camera-frame ``dst``). numpy inputs give float64 numpy; if either point set is a torch
        tensor the result is a torch tensor with its dtype and device.

    Raises:
        So3poseError: wrong shapes, N = 0; for numpy inputs also non-finite values, negative
            weights or an all-zero weight vector. The torch path does no value checks (it stays
            free of device synchronisation for batched use in voting); there, a batch element
            with all-zero weights gets an arbitrary rotation.

    Notes:
        With fewer than 3 non-collinear points the rotation is not unique; a valid rotation
        that attains the minimum is still returned.

    Example:
        >>> from so3pose.geometry import rotvec_to_rotmat
        >>> src = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        >>> R_true = rotvec_to_rotmat([0.0, 0.0, np.pi / 2])
        >>> R, t = fit_rigid(src, src @ R_true.T + [0.1, 0.2, 0.3])
        >>> bool(np.allclose(R, R_true)), t.round(12)
        (True, array([0.1, 0.2, 0.3]))
    """
    if isinstance(src, torch.Tensor) or isinstance(dst, torch.Tensor):
        return _fit_rigid_torch(src, dst, weights)
    return _fit_rigid_numpy(src, dst, weights)


def _check_shapes(src: Any, dst: Any, weights: Any) -> None:
    dims = check_shape(src, "*batch N 3", "src")
    check_shape(dst, "*batch N 3", "dst", dims)
    if weights is not None:
        check_shape(weights, "*batch N", "weights", dims)
    if dims["N"] == 0:
        raise So3poseError("src: need at least one point to fit a rigid transform, got N = 0")
    batches = [tuple(src.shape[:-2]), tuple(dst.shape[:-2])]
    if weights is not None:
        batches.append(tuple(weights.shape[:-1]))
    try:
        np.broadcast_shapes(*batches)
    except ValueError:
        raise So3poseError(
            f"src, dst, weights: batch dims do not broadcast: {', '.join(map(str, batches))}"
        ) from None


def _fit_rigid_numpy(src: Any, dst: Any, weights: Any) -> tuple[np.ndarray, np.ndarray]:
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    _check_shapes(src, dst, w)
    for name, a in (("src", src), ("dst", dst), ("weights", w)):
        if a is not None and not np.all(np.isfinite(a)):
            raise So3poseError(f"{name}: contains NaN or inf")
    if w is None:
        w = np.ones(src.shape[-2])
    if np.any(w < 0):
        raise So3poseError("weights: must be non-negative")
    wsum = w.sum(axis=-1, keepdims=True)
    if np.any(wsum <= 0):
        raise So3poseError("weights: every batch element needs at least one positive weight")
    wn = (w / wsum)[..., None]  # (*batch, N, 1), sums to 1 over N
    mu_s = (wn * src).sum(axis=-2)
    mu_d = (wn * dst).sum(axis=-2)
    C = np.swapaxes((dst - mu_d[..., None, :]) * wn, -1, -2) @ (src - mu_s[..., None, :])
    U, _, Vt = np.linalg.svd(C)
    d = np.where(np.linalg.det(U @ Vt) < 0, -1.0, 1.0)
    U = U * np.stack([np.ones_like(d), np.ones_like(d), d], axis=-1)[..., None, :]
    R = U @ Vt
    t = mu_d - (R @ mu_s[..., None])[..., 0]
    return R, t


def _fit_rigid_torch(src: Any, dst: Any, weights: Any) -> tuple[torch.Tensor, torch.Tensor]:
    ref = src if isinstance(src, torch.Tensor) else dst
    dtype = ref.dtype if ref.dtype in (torch.float32, torch.float64) else torch.float32
    src = torch.as_tensor(src, dtype=dtype, device=ref.device)
    dst = torch.as_tensor(dst, dtype=dtype, device=ref.device)
    w = None if weights is None else torch.as_tensor(weights, dtype=dtype, device=ref.device)
    _check_shapes(src, dst, w)
    if w is None:
        mu_s, mu_d = src.mean(dim=-2), dst.mean(dim=-2)
        wn = None
    else:
        wsum = w.sum(dim=-1, keepdim=True).clamp_min(torch.finfo(dtype).tiny)
        wn = (w / wsum)[..., None]
        mu_s, mu_d = (wn * src).sum(dim=-2), (wn * dst).sum(dim=-2)
    dc = dst - mu_d[..., None, :]
    if wn is None:
        dc = dc / src.shape[-2]
    else:
        dc = dc * wn
    C = dc.transpose(-1, -2) @ (src - mu_s[..., None, :])
    U, _, Vt = torch.linalg.svd(C)
    d = torch.where(torch.linalg.det(U @ Vt) < 0, -1.0, 1.0).to(dtype)
    U = torch.cat([U[..., :2], U[..., 2:] * d[..., None, None]], dim=-1)
    R = U @ Vt
    t = mu_d - (R @ mu_s[..., None])[..., 0]
    return R, t
