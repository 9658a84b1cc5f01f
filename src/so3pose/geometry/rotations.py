"""Rotations: uniform sampling, conversions between representations, geodesic distance.

Representations (roma naming, ``a_to_b`` converters):
    rotmat    (*batch, 3, 3) rotation matrix, acting on column vectors: ``x' = R @ x``.
    unitquat  (*batch, 4) unit quaternion, **scalar first (w, x, y, z)** — NOT scipy's
              (x, y, z, w). ``q`` and ``-q`` are the same rotation; outputs have ``w >= 0``.
    rotvec    (*batch, 3) rotation vector: axis times angle in radians (angle in [0, pi]).

Every function accepts any number of leading batch dims ``*batch``. The converters accept numpy
arrays (computed in float64 unless the input is float32) and torch tensors (dtype and device
kept); ``is_rotation_matrix`` is in ``so3pose.geometry.checks`` and re-exported here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from so3pose.errors import So3poseError
from so3pose.geometry.checks import check_shape, is_rotation_matrix

__all__ = [
    "geodesic_angle",
    "is_rotation_matrix",
    "random_rotmat",
    "random_rotmat_torch",
    "rotmat_to_rotvec",
    "rotmat_to_unitquat",
    "rotvec_to_rotmat",
    "skew",
    "unitquat_to_rotmat",
]


def _float(x: Any) -> Any:
    """Torch tensors pass (floating) as they are; anything else becomes a float numpy array."""
    if isinstance(x, torch.Tensor):
        return x if x.is_floating_point() else x.double()
    x = np.asarray(x)
    return x if x.dtype in (np.float32, np.float64) else x.astype(np.float64)


def _stack(xs: list[Any], axis: int) -> Any:
    if isinstance(xs[0], torch.Tensor):
        return torch.stack(xs, dim=axis)
    return np.stack(xs, axis=axis)


def _norm(x: Any) -> Any:
    """Euclidean norm over the last axis, keeping it (shape (..., 1))."""
    if isinstance(x, torch.Tensor):
        return torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    return np.linalg.norm(x, axis=-1, keepdims=True)


def _transpose(R: Any) -> Any:
    return R.transpose(-1, -2) if isinstance(R, torch.Tensor) else np.swapaxes(R, -1, -2)


def skew(v: Any) -> Any:
    """Cross-product matrix: ``skew(v) @ x == cross(v, x)``.

    Args:
        v: (*batch, 3) vectors, numpy or torch.

    Returns:
        (*batch, 3, 3) skew-symmetric matrices, same backend as ``v``.

    Example:
        >>> skew([1.0, 2.0, 3.0]) @ [0.0, 0.0, 1.0]  # cross((1, 2, 3), (0, 0, 1))
        array([ 2., -1.,  0.])
    """
    v = _float(v)
    check_shape(v, "*batch 3", "v")
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = x * 0
    rows = [_stack([o, -z, y], -1), _stack([z, o, -x], -1), _stack([-y, x, o], -1)]
    return _stack(rows, -2)


def unitquat_to_rotmat(q: Any) -> Any:
    """Rotation matrices from quaternions in **(w, x, y, z)** order.

    Args:
        q: (*batch, 4) quaternions, scalar first; normalised here (so any non-zero q works).

    Returns:
        (*batch, 3, 3) rotation matrices, same backend/dtype as ``q``.

    Convention: scalar-first (w, x, y, z); scipy's ``Rotation.from_quat`` is (x, y, z, w).

    Example:
        >>> q = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # 90 degrees about z
        >>> unitquat_to_rotmat(q).round(12) + 0.0
        array([[ 0., -1.,  0.],
               [ 1.,  0.,  0.],
               [ 0.,  0.,  1.]])
    """
    q = _float(q)
    check_shape(q, "*batch 4", "q")
    q = q / _norm(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    rows = [
        _stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)], -1),
        _stack([2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)], -1),
        _stack([2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], -1),
    ]
    return _stack(rows, -2)


def rotmat_to_unitquat(R: Any) -> Any:
    """Unit quaternions **(w, x, y, z)**, with ``w >= 0``, from rotation matrices.

    Uses Shepperd's method (the branch with the largest of 4w², 4x², 4y², 4z² per matrix), which
    is accurate for every angle, including 0 and pi.

    Args:
        R: (*batch, 3, 3) rotation matrices, numpy or torch.

    Returns:
        (*batch, 4) unit quaternions, scalar first, same backend/dtype as ``R``.

    Example:
        >>> rotmat_to_unitquat(np.diag([1.0, -1.0, -1.0]))  # 180 degrees about x: (w, x, y, z)
        array([0., 1., 0., 0.])
    """
    R = _float(R)
    check_shape(R, "*batch 3 3", "R")
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    tr = r00 + r11 + r22
    # Rows: 4 * q * q_i for i = w, x, y, z (the i-th entry of row i is 4 q_i^2).
    cands = _stack(
        [
            _stack([1 + tr, r21 - r12, r02 - r20, r10 - r01], -1),
            _stack([r21 - r12, 1 + 2 * r00 - tr, r01 + r10, r02 + r20], -1),
            _stack([r02 - r20, r01 + r10, 1 + 2 * r11 - tr, r12 + r21], -1),
            _stack([r10 - r01, r02 + r20, r12 + r21, 1 + 2 * r22 - tr], -1),
        ],
        -2,
    )
    diag = _stack([1 + tr, 1 + 2 * r00 - tr, 1 + 2 * r11 - tr, 1 + 2 * r22 - tr], -1)
    if isinstance(R, torch.Tensor):
        best = diag.argmax(dim=-1)
        idx = best[..., None, None].expand(*best.shape, 1, 4)
        q: Any = torch.gather(cands, -2, idx)[..., 0, :]
        q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
        return torch.where(q[..., :1] < 0, -q, q)
    best = diag.argmax(axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def rotvec_to_rotmat(rotvec: Any) -> Any:
    """Rotation matrices from rotation vectors (Rodrigues), stable at angle 0.

    ``R = I + sinc(θ) K + ½ sinc²(θ/2) K²`` with ``K = skew(rotvec)``, θ = |rotvec|; no branch
    and no division by θ, so tiny angles are exact to rounding.

    Args:
        rotvec: (*batch, 3) axis * angle, radians; numpy or torch.

    Returns:
        (*batch, 3, 3) rotation matrices, same backend/dtype as ``rotvec``.

    Example:
        >>> R = rotvec_to_rotmat([0.0, 0.0, np.pi / 2])  # 90 degrees about z
        >>> (R @ [1.0, 0.0, 0.0]).round(12) + 0.0  # the x axis turns into the y axis
        array([0., 1., 0.])
        >>> rotvec_to_rotmat(torch.zeros(5, 3)).shape  # batch dims, torch in, torch out
        torch.Size([5, 3, 3])
    """
    rotvec = _float(rotvec)
    check_shape(rotvec, "*batch 3", "rotvec")
    K = skew(rotvec)
    theta = _norm(rotvec)[..., None]  # (*batch, 1, 1)
    if isinstance(rotvec, torch.Tensor):
        a: Any = torch.sinc(theta / math.pi)
        b: Any = 0.5 * torch.sinc(theta / (2 * math.pi)) ** 2
        eye: Any = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    else:
        a = np.sinc(theta / np.pi)
        b = 0.5 * np.sinc(theta / (2 * np.pi)) ** 2
        eye = np.eye(3, dtype=rotvec.dtype)
    return eye + a * K + b * (K @ K)


def rotmat_to_rotvec(R: Any) -> Any:
    """Rotation vectors (axis * angle, angle in [0, pi]) from rotation matrices.

    Goes through :func:`rotmat_to_unitquat` and ``θ = 2 atan2(|v|, w)``, accurate near 0 and pi.
    At exactly pi the sign of the axis is arbitrary (both are the same rotation).

    Args:
        R: (*batch, 3, 3) rotation matrices, numpy or torch.

    Returns:
        (*batch, 3) rotation vectors in radians, same backend/dtype as ``R``.

    Example:
        >>> rotmat_to_rotvec(rotvec_to_rotmat([0.1, -0.2, 0.3])).round(12)
        array([ 0.1, -0.2,  0.3])
    """
    q = rotmat_to_unitquat(R)
    w, v = q[..., :1], q[..., 1:]
    s = _norm(v)  # sin(θ/2); where it is 0, θ = 0 and the limit of θ / s is 2 (w = 1)
    if isinstance(q, torch.Tensor):
        theta: Any = 2 * torch.atan2(s, w)
        scale: Any = torch.where(s > 0, theta / torch.where(s > 0, s, 1.0), 2.0)
    else:
        theta = 2 * np.arctan2(s, w)
        scale = np.where(s > 0, theta / np.where(s > 0, s, 1.0), 2.0)
    return v * scale


def geodesic_angle(R1: Any, R2: Any) -> Any:
    """Angle in radians, in [0, pi], of the relative rotation ``R1^T R2``.

    Computed as ``atan2(|vee(M - M^T)| / 2, (tr M - 1) / 2)`` with ``M = R1^T R2``, which is
    accurate near 0 and near pi (``arccos`` of the trace loses half the digits at both ends).

    Args:
        R1: (*batch, 3, 3) rotation matrices, numpy or torch.
        R2: (*batch, 3, 3), broadcastable against ``R1`` (if only one is a tensor, the other
            is converted to it).

    Returns:
        (*batch,) angles in radians (numpy array or tensor; a 0-d array for single matrices).

    Example:
        >>> R = rotvec_to_rotmat([0.3, 0.0, 0.4])  # 0.5 rad about the axis (0.6, 0, 0.8)
        >>> round(float(geodesic_angle(np.eye(3), R)), 12)
        0.5
    """
    R1, R2 = _float(R1), _float(R2)
    if isinstance(R1, torch.Tensor) != isinstance(R2, torch.Tensor):  # mixed: use torch
        ref = R1 if isinstance(R1, torch.Tensor) else R2
        R1 = torch.as_tensor(R1, dtype=ref.dtype, device=ref.device)
        R2 = torch.as_tensor(R2, dtype=ref.dtype, device=ref.device)
    check_shape(R1, "*batch 3 3", "R1")
    check_shape(R2, "*batch 3 3", "R2")
    M = _transpose(R1) @ R2
    A = M - _transpose(M)
    sin2 = _norm(_stack([A[..., 2, 1], A[..., 0, 2], A[..., 1, 0]], -1))[..., 0]
    cos2 = M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1
    if isinstance(M, torch.Tensor):
        return torch.atan2(sin2, cos2)
    return np.arctan2(sin2, cos2)


def random_rotmat(n: int | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
    """Rotation matrices drawn uniformly (Haar measure) on SO(3).

    Normalised 4-d Gaussian samples are uniform on S³, hence uniform unit quaternions, hence
    Haar-uniform rotations.

    Args:
        n: number of matrices; ``None`` returns a single (3, 3) matrix.
        rng: numpy Generator (``np.random.default_rng()`` when None).

    Returns:
        (3, 3) or (n, 3, 3) float64 rotation matrices.
    """
    if n is not None and (not isinstance(n, (int, np.integer)) or n < 0):
        raise So3poseError(f"n: expected a non-negative int or None, got {n!r}")
    rng = np.random.default_rng() if rng is None else rng
    q = rng.standard_normal((1 if n is None else int(n), 4))
    q = _resample_tiny(q, rng)
    R = unitquat_to_rotmat(q)
    return R[0] if n is None else R


def _resample_tiny(q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Redraw the (probability ~0) samples whose norm is too small to normalise safely."""
    bad = np.linalg.norm(q, axis=-1) < 1e-8
    while bad.any():
        q[bad] = rng.standard_normal((int(bad.sum()), 4))
        bad = np.linalg.norm(q, axis=-1) < 1e-8
    return q


def random_rotmat_torch(
    n: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Uniform (Haar) random rotation matrices as a torch tensor.

    Args:
        n: number of matrices.
        generator: optional ``torch.Generator``; samples are drawn on its device, then moved.
        dtype: output floating dtype (sampling is done in float64).
        device: output device (default: the generator's device, else CPU).

    Returns:
        (n, 3, 3) rotation matrices.
    """
    gen_device = generator.device if generator is not None else device
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64, device=gen_device)
    norm = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    # Norm < 1e-8 has probability ~1e-32; fall back to the identity quaternion there.
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=q.dtype, device=q.device)
    q = torch.where(norm < 1e-8, ident, q)
    R = unitquat_to_rotmat(q)
    return R.to(dtype=dtype, device=device if device is not None else R.device)
