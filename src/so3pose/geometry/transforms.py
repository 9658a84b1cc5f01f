"""Rigid transforms as (R, t) pairs: apply, invert, compose, convert to/from 4x4 matrices.

Convention: column vectors, ``x_a = R_a_b @ x_b + t_a_b`` (name transforms target-then-source,
so ``compose_poses(R_a_b, t_a_b, R_b_c, t_b_c)`` gives ``(R_a_c, t_a_c)``). Rotations are
(*batch, 3, 3), translations (*batch, 3), point sets (*batch, N, 3); batch dims broadcast.
Every function takes numpy arrays or torch tensors and returns the same backend.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from so3pose.geometry.checks import check_shape

__all__ = ["compose_poses", "invert_pose", "pose_from_matrix", "pose_to_matrix", "transform_points"]


def _T(R: Any) -> Any:
    return R.transpose(-1, -2) if isinstance(R, torch.Tensor) else np.swapaxes(R, -1, -2)


def _as(x: Any, like: Any) -> Any:
    """``x`` in the backend of ``like`` (numpy float64, or a tensor with like's dtype/device)."""
    if isinstance(like, torch.Tensor):
        return torch.as_tensor(x, dtype=like.dtype, device=like.device)
    return np.asarray(x, dtype=np.float64)


def transform_points(R: Any, t: Any, pts: Any) -> Any:
    """Apply ``x' = R @ x + t`` to each point.

    Args:
        R: (*batch, 3, 3) rotations (e.g. ``R_cam_obj``).
        t: (*batch, 3) translations, metres.
        pts: (*batch, N, 3) points in the source frame (e.g. ``pts_obj``), metres.

    Returns:
        (*batch, N, 3) points in the target frame (e.g. ``pts_cam``).

    Example:
        >>> R_cam_obj = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # z, 90°
        >>> transform_points(R_cam_obj, [0.0, 0.0, 1.0], [[1.0, 0.0, 0.0]])  # pts_obj -> pts_cam
        array([[0., 1., 1.]])
    """
    like = next((a for a in (pts, R, t) if isinstance(a, torch.Tensor)), None)
    R, t, pts = (_as(a, like) for a in (R, t, pts))
    check_shape(R, "*batch 3 3", "R")
    check_shape(t, "*batch 3", "t")
    check_shape(pts, "*batch N 3", "pts")
    return pts @ _T(R) + t[..., None, :]


def invert_pose(R: Any, t: Any) -> tuple[Any, Any]:
    """Inverse transform: from ``(R_a_b, t_a_b)`` to ``(R_b_a, t_b_a) = (R^T, -R^T t)``.

    Args:
        R: (*batch, 3, 3) rotations.
        t: (*batch, 3) translations, metres.

    Returns:
        (R_inv (*batch, 3, 3), t_inv (*batch, 3)).

    Example:
        >>> R_a_b = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        >>> R_b_a, t_b_a = invert_pose(R_a_b, [0.1, 0.2, 0.3])
        >>> t_b_a.round(12) + 0.0
        array([-0.2,  0.1, -0.3])
        >>> R, t = compose_poses(R_a_b, [0.1, 0.2, 0.3], R_b_a, t_b_a)  # T_a_b ∘ T_b_a
        >>> bool(np.allclose(R, np.eye(3)) and np.allclose(t, 0.0))
        True
    """
    like = R if isinstance(R, torch.Tensor) else t
    R, t = _as(R, like), _as(t, like)
    check_shape(R, "*batch 3 3", "R")
    check_shape(t, "*batch 3", "t")
    R_inv = _T(R)
    return R_inv, -(R_inv @ t[..., None])[..., 0]


def compose_poses(R1: Any, t1: Any, R2: Any, t2: Any) -> tuple[Any, Any]:
    """Composition ``T1 ∘ T2`` (apply T2 first): ``(R1 R2, R1 t2 + t1)``.

    With frame names: ``compose_poses(R_a_b, t_a_b, R_b_c, t_b_c) -> (R_a_c, t_a_c)``.

    Args:
        R1, t1: (*batch, 3, 3), (*batch, 3) the outer transform (b to a).
        R2, t2: (*batch, 3, 3), (*batch, 3) the inner transform (c to b).

    Returns:
        (R (*batch, 3, 3), t (*batch, 3)).
    """
    like = next((a for a in (R1, t1, R2, t2) if isinstance(a, torch.Tensor)), None)
    R1, t1, R2, t2 = (_as(a, like) for a in (R1, t1, R2, t2))
    for name, a, spec in (
        ("R1", R1, "*b 3 3"),
        ("t1", t1, "*b 3"),
        ("R2", R2, "*b 3 3"),
        ("t2", t2, "*b 3"),
    ):
        check_shape(a, spec, name)
    return R1 @ R2, (R1 @ t2[..., None])[..., 0] + t1


def pose_to_matrix(R: Any, t: Any) -> Any:
    """Homogeneous (*batch, 4, 4) matrices ``[[R, t], [0, 0, 0, 1]]`` from R (*batch, 3, 3), t.

    Example:
        >>> pose_to_matrix(np.eye(3), [1.0, 2.0, 3.0])
        array([[1., 0., 0., 1.],
               [0., 1., 0., 2.],
               [0., 0., 1., 3.],
               [0., 0., 0., 1.]])
    """
    like = R if isinstance(R, torch.Tensor) else t
    R, t = _as(R, like), _as(t, like)
    check_shape(R, "*batch 3 3", "R")
    check_shape(t, "*batch 3", "t")
    if isinstance(R, torch.Tensor):
        batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
        T: Any = torch.zeros(*batch, 4, 4, dtype=R.dtype, device=R.device)
    else:
        batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
        T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return T


def pose_from_matrix(T: Any) -> tuple[Any, Any]:
    """Split (*batch, 4, 4) homogeneous matrices into (R (*batch, 3, 3), t (*batch, 3)).

    The last row is not checked; the blocks are returned as copies.
    """
    T = _as(T, T if isinstance(T, torch.Tensor) else None)
    check_shape(T, "*batch 4 4", "T")
    R, t = T[..., :3, :3], T[..., :3, 3]
    if isinstance(T, torch.Tensor):
        return R.clone(), t.clone()
    return R.copy(), t.copy()
