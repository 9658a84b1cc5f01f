"""Exact k-nearest-neighbour search on point clouds, memory linear in N.

A dense ``N x N`` distance matrix at 12800 points is 655 MB per sample. Two exact methods:

- ``"brute"``: queries processed ``chunk_size`` at a time (working set ``B * chunk_size * N``
  distances), any device; time is quadratic in N, which a GPU absorbs easily.
- ``"kdtree"``: scipy's cKDTree per sample, CPU only, ``O(N log N)``; much faster on a CPU at
  large N (12800 points: ~0.05 s instead of ~1 s).

``"auto"`` (default) picks ``"kdtree"`` for CPU tensors and ``"brute"`` otherwise.
"""

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from so3pose.errors import So3poseError

__all__ = ["dilated", "gather_neighbors", "knn_indices", "max_over_neighbors"]


@torch.no_grad()
def knn_indices(points: Tensor, k: int, chunk_size: int = 1024, method: str = "auto") -> Tensor:
    """Indices of the ``k`` nearest neighbours of every point, the point itself first.

    Args:
        points: ``(B, N, 3)`` point clouds (any frame, any float dtype, any device).
        k: neighbours per point, including the point itself; ``1 <= k <= N``.
        chunk_size: query points processed at once by ``"brute"`` (memory
            ``B * chunk_size * N`` distances).
        method: ``"auto"``, ``"brute"`` or ``"kdtree"`` (CPU only), see the module docstring.

    Returns:
        ``(B, N, k)`` int64 indices into the N axis, sorted by increasing distance; column 0 is
        the point itself (also when duplicates of it exist). Ties are broken arbitrarily.
    """
    if points.dim() != 3 or points.shape[-1] != 3:
        raise So3poseError(f"knn_indices: points must be (B, N, 3), got {tuple(points.shape)}")
    b, n, _ = points.shape
    if not 1 <= k <= n:
        raise So3poseError(f"knn_indices: k must be in [1, N={n}], got {k}")
    if chunk_size < 1:
        raise So3poseError(f"knn_indices: chunk_size must be >= 1, got {chunk_size}")
    if not bool(torch.isfinite(points).all()):
        raise So3poseError("knn_indices: points contain NaN or inf")
    if method == "auto":
        method = "kdtree" if points.device.type == "cpu" else "brute"
    if method == "kdtree":
        return _knn_kdtree(points, k)
    if method != "brute":
        raise So3poseError(f"knn_indices: method must be auto, brute or kdtree, got {method!r}")
    with torch.autocast(points.device.type, enabled=False):  # no bf16/fp16 distances (AMP)
        return _knn_brute(points.float(), k, chunk_size)


def _knn_brute(points: Tensor, k: int, chunk_size: int) -> Tensor:
    """:func:`knn_indices` by chunked distance matrices (float32, autocast off)."""
    b, n, _ = points.shape
    # Centring reduces cancellation in |a|^2 + |b|^2 - 2 a.b (distances are unchanged).
    pts = points - points.mean(dim=1, keepdim=True)
    sq = (pts * pts).sum(dim=-1)  # (B, N)
    out = torch.empty(b, n, k, dtype=torch.int64, device=points.device)
    for start in range(0, n, chunk_size):
        stop = min(start + chunk_size, n)
        q = pts[:, start:stop]  # (B, c, 3)
        # d[b, i, j] = |q_i|^2 + |p_j|^2 - 2 q_i . p_j
        d = torch.baddbmm(sq[:, None, :], q, pts.transpose(1, 2), alpha=-2.0)
        d.add_(sq[:, start:stop, None])
        rows = torch.arange(stop - start, device=points.device)
        d[:, rows, rows + start] = float("-inf")  # the point itself always comes first
        out[:, start:stop] = d.topk(k, dim=-1, largest=False, sorted=True).indices
    return out


def _self_first(idx: np.ndarray) -> np.ndarray:
    """Put each row's own index in column 0 (dropping its later copy, or the last column)."""
    n, k = idx.shape
    own = np.arange(n)[:, None]
    full = np.concatenate([own, idx], axis=1)  # (n, k + 1)
    drop = np.concatenate([np.zeros((n, 1), bool), idx == own], axis=1)
    # drop the later copy of self if any, else the last column; stable order otherwise
    no_copy = ~drop.any(axis=1)
    drop[no_copy, -1] = True
    return full[~drop].reshape(n, k)


def _knn_kdtree(points: Tensor, k: int) -> Tensor:
    if points.device.type != "cpu":
        raise So3poseError("knn_indices: method 'kdtree' needs CPU tensors; use 'brute'")
    workers = max(torch.get_num_threads(), 1)
    pts = points.detach().to(torch.float64).numpy()
    out = np.empty(pts.shape[:2] + (k,), dtype=np.int64)
    for b in range(pts.shape[0]):
        _, idx = cKDTree(pts[b]).query(pts[b], k=k, workers=workers)
        out[b] = _self_first(np.asarray(idx, dtype=np.int64).reshape(-1, k))
    return torch.from_numpy(out)


def gather_neighbors(x: Tensor, idx: Tensor) -> Tensor:
    """Gather per-neighbour features.

    Args:
        x: ``(B, ..., N)`` features with the point axis last (e.g. VN ``(B, C, 3, N)``).
        idx: ``(B, M, k)`` indices into the N axis, e.g. from :func:`knn_indices` (M = N), or
            a chunk of its rows.

    Returns:
        ``(B, ..., M, k)`` with ``out[b, ..., i, j] = x[b, ..., idx[b, i, j]]``.
    """
    b, n = x.shape[0], x.shape[-1]
    if idx.dim() != 3 or idx.shape[0] != b:
        raise So3poseError(f"gather_neighbors: idx must be (B={b}, M, k), got {tuple(idx.shape)}")
    m, kk = idx.shape[1], idx.shape[2]
    mid = x.shape[1:-1]
    flat = x.reshape(b, -1, n)
    index = idx.reshape(b, 1, m * kk).expand(b, flat.shape[1], m * kk)  # stride-0, no copy
    return torch.gather(flat, 2, index).reshape(b, *mid, m, kk)


def max_over_neighbors(x: Tensor, idx: Tensor) -> Tensor:
    """``gather_neighbors(x, idx).amax(-1)`` without the ``(B, C, M, k)`` tensor's slow layout.

    The features are gathered point-major, ``(B*N, C)`` rows picked with one ``index_select``,
    and the max runs over whole rows: 2-4x faster than the gather along the last axis and a max
    over its short trailing dimension (``benchmarks/run.py`` pair), with the same values.

    Args:
        x: ``(B, C, N)`` features with the point axis last.
        idx: ``(B, M, k)`` indices into the N axis.

    Returns:
        ``(B, C, M)`` with ``out[b, c, i] = max_j x[b, c, idx[b, i, j]]``.
    """
    b, c, n = x.shape
    if idx.dim() != 3 or idx.shape[0] != b:
        raise So3poseError(f"max_over_neighbors: idx must be (B={b}, M, k), got {tuple(idx.shape)}")
    m, kk = idx.shape[1], idx.shape[2]
    rows = x.transpose(1, 2).reshape(b * n, c)
    flat = (idx + torch.arange(b, device=idx.device).view(b, 1, 1) * n).reshape(-1)
    return rows.index_select(0, flat).view(b, m, kk, c).amax(dim=2).transpose(1, 2)


def dilated(idx: Tensor, k: int, dilation: int) -> Tensor:
    """Every ``dilation``-th of the first ``k * dilation`` neighbours (DGCNN's dilated kNN).

    Args:
        idx: ``(B, N, k')`` neighbour indices sorted by distance (column 0: the point itself).
        k: neighbours to keep.
        dilation: step between kept columns; 1 keeps the ``k`` nearest.

    Returns:
        ``(B, N, min(k, ceil(k' / dilation)))`` indices: columns ``0, d, 2d, ...`` (the point
        itself first), so the same number of edges covers a neighbourhood ``dilation`` times
        larger in point count.
    """
    if k < 1 or dilation < 1:
        raise So3poseError(f"dilated: k and dilation must be >= 1, got {k}, {dilation}")
    return idx[:, :, : k * dilation : dilation]
