"""Cheap argument checks for geometry helpers: shapes and rotation matrices.

Shape specs are strings of space-separated dims, as in the docstrings (see ``so3pose.typed``):
an integer is a fixed size, a letter binds a size that must agree everywhere it is used in one
call, ``*name`` (first item only) matches any number of leading batch dims, and ``_`` matches any
single size. Example: ``check_shape(pts, "*batch N 3", "pts")``.

A failed check raises :class:`so3pose.errors.So3poseError` whose message names the argument, so
that bad user input reaches the command line as a one-line error.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from so3pose.errors import So3poseError


def _shape_str(shape: tuple[int, ...]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def check_shape(x: Any, spec: str, name: str, dims: dict[str, int] | None = None) -> dict[str, int]:
    """Check that ``x.shape`` matches ``spec``; return the bound named dims.

    Args:
        x: a numpy array or torch tensor (anything with ``.shape``).
        spec: e.g. ``"N 3"``, ``"*batch N 3"``, ``"B C 3 N"``, ``"3 3"``.
        name: argument name used in the error message.
        dims: sizes already bound by earlier checks in the same call (updated in place), so that
            e.g. ``src`` and ``dst`` must share ``N``. The leading ``*batch`` group is bound as
            ``dims["*batch"]`` is NOT done (batch dims may broadcast); only letters are bound.

    Returns:
        The dict of bound letter dims (the same object as ``dims`` when given).

    Raises:
        So3poseError: when ``x`` has no shape, the wrong number of dims, or a mismatching size.

    Example:
        >>> check_shape(np.zeros((4, 100, 3)), "*batch N 3", "pts")
        {'N': 100}
        >>> check_shape(np.zeros((100, 2)), "N 3", "pts")
        Traceback (most recent call last):
            ...
        so3pose.errors.So3poseError: pts: expected shape (N, 3), got (100, 2)
    """
    if dims is None:
        dims = {}
    shape = getattr(x, "shape", None)
    if shape is None:
        want = "(" + ", ".join(spec.split()) + ")"
        raise So3poseError(f"{name}: expected an array of shape {want}, got {type(x).__name__}")
    shape = tuple(int(s) for s in shape)
    given = dict(dims)
    items = spec.split()
    star = bool(items) and items[0].startswith("*")
    fixed = items[1:] if star else items
    ok = len(shape) >= len(fixed) if star else len(shape) == len(fixed)
    if ok:
        tail = shape[len(shape) - len(fixed) :]
        for item, size in zip(fixed, tail, strict=True):
            if item == "_":
                continue
            if item.isdigit():
                ok = size == int(item)
            elif item in dims:
                ok = dims[item] == size
            else:
                dims[item] = size
            if not ok:
                break
    if not ok:
        bound = ", ".join(f"{k}={v}" for k, v in given.items() if k in fixed)
        hint = f" with {bound}" if bound else ""
        want = "(" + ", ".join(items) + ")"
        raise So3poseError(f"{name}: expected shape {want}{hint}, got {_shape_str(shape)}")
    return dims


def is_rotation_matrix(R: Any, atol: float = 1e-6) -> bool:
    """Whether every matrix in ``R`` is a proper rotation (orthonormal with det +1).

    Args:
        R: (*batch, 3, 3) numpy array (a torch tensor is converted to numpy).
        atol: absolute tolerance on ``R^T R - I`` (max abs entry) and on ``det(R) - 1``.

    Returns:
        True when ``R`` has shape (*batch, 3, 3), is finite, and all matrices are rotations.
        An empty batch gives True.

    Example:
        >>> is_rotation_matrix(np.eye(3)), is_rotation_matrix(np.diag([1.0, 1.0, -1.0]))
        (True, False)
    """
    if hasattr(R, "detach"):
        R = R.detach().cpu().numpy()
    R = np.asarray(R, dtype=np.float64)
    if R.ndim < 2 or R.shape[-2:] != (3, 3) or not np.all(np.isfinite(R)):
        return False
    if R.size == 0:
        return True
    RtR = np.swapaxes(R, -1, -2) @ R
    orth = np.abs(RtR - np.eye(3)).max() <= atol
    det = np.abs(np.linalg.det(R) - 1.0).max() <= atol
    return bool(orth and det)


def check_rotation_matrix(R: Any, name: str, atol: float = 1e-6) -> None:
    """Raise :class:`So3poseError` naming ``name`` unless ``R`` holds proper rotation matrices.

    Args:
        R: (*batch, 3, 3) numpy array or torch tensor.
        name: argument name used in the error message.
        atol: tolerance, as in :func:`is_rotation_matrix`.
    """
    check_shape(R, "*batch 3 3", name)
    if not is_rotation_matrix(R, atol=atol):
        raise So3poseError(f"{name}: not a rotation matrix (needs R^T R = I and det R = +1)")
