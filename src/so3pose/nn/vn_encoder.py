"""SO(3)-equivariant point encoder, VN-DGCNN style (DESIGN §3, paper §3.1).

Stage 1 builds, for every point i and each of its k nearest neighbours j, the edge feature
``(x_j - x_i, x_i[, n_i])`` (vector channels), applies a fused VN linear + batch-norm + leaky
block and mean-pools over the neighbours. Later stages do the same on the features
``(f_j - f_i, f_i)``, with the same kNN graph (computed once on xyz). The per-point outputs of all
stages are concatenated with a global feature (mean over points), giving ``F_equi``.

Implementation note: a VN linear map of a concatenated edge feature splits as
``W [f_j - f_i; f_i; g_i] = A f_j + (B - A) f_i + C g_i``; :class:`VNEdgeConv` applies the
weights per point first and gathers only the ``A f`` part, which is exactly the same function
with ``c_out`` instead of ``2 c_in`` channels at the neighbour level (less memory and time).
"""

import torch
from torch import Tensor, nn

from so3pose.errors import So3poseError
from so3pose.nn import compiled
from so3pose.nn.knn import dilated, gather_neighbors, knn_indices
from so3pose.nn.vn_layers import (
    VNBatchNorm,
    VNLinear,
    VNLinearLeakyReLU,
    _mix,
    check_vn,
    vn_bn_leaky_relu,
)

__all__ = [
    "POINT_CHUNK",
    "VNEdgeConv",
    "VNPointEncoder",
    "check_dilations",
    "check_global_pool",
    "check_points",
]

POINT_CHUNK = 256
"""Default eval-mode point chunk of :class:`VNEdgeConv` (points per chunk times the batch)."""


def check_points(x: Tensor, name: str, b: int | None = None, n: int | None = None) -> None:
    """Raise :class:`So3poseError` unless ``x`` is ``(B, N, 3)`` (with the given B and N)."""
    if x.dim() != 3 or x.shape[-1] != 3:
        raise So3poseError(f"{name} must have shape (B, N, 3), got {tuple(x.shape)}")
    if (b is not None and x.shape[0] != b) or (n is not None and x.shape[1] != n):
        raise So3poseError(f"{name} must have shape ({b}, {n}, 3), got {tuple(x.shape)}")


def check_dilations(dilations: tuple[int, ...] | None, n_stages: int, name: str) -> tuple[int, ...]:
    """Per-stage kNN dilations (default all 1); raise :class:`So3poseError` if malformed."""
    if dilations is None:
        return (1,) * n_stages
    out = tuple(int(d) for d in dilations)
    if len(out) != n_stages or min(out) < 1:
        raise So3poseError(f"{name}: dilations must be {n_stages} integers >= 1, got {dilations}")
    return out


def check_global_pool(global_pool: str, region_step: int, name: str) -> None:
    """Raise :class:`So3poseError` unless ``global_pool`` is scene/region and the step >= 1."""
    if global_pool not in ("scene", "region") or region_step < 1:
        raise So3poseError(
            f"{name}: global_pool must be 'scene' or 'region' and region_step >= 1, "
            f"got {global_pool!r}, {region_step}"
        )


class VNEdgeConv(nn.Module):
    """Equivariant edge convolution: VN block on ``(f_j - f_i, f_i[, g_i])``, mean over j.

    Args:
        c_in: channels of the neighbour features ``f``.
        c_out: output channels.
        c_center: channels of extra per-point features ``g`` (e.g. normals), 0 for none.
        share_direction: one leaky-ReLU direction for all output channels.
        negative_slope: leak of the vector leaky ReLU.
        point_chunk: when batch norm uses running statistics (eval mode), points are processed
            ``point_chunk // B`` (at least 32) at a time: same values, faster, less memory. At
            256 (512 before) the ``(B, C, 3, chunk, k)`` edge tensors of ``small`` are a few MB,
            which glibc's malloc reuses instead of mapping fresh pages for each: a fresh
            ``Estimator.predict`` of a demo frame took 91-98 ms instead of 162 ms
            (docs/experiments.md, "Page faults").

    The parameters are those of ``VNLinearLeakyReLU(2 c_in + c_center, c_out)`` acting on the
    concatenated edge feature: ``linear.weight`` and ``direction.weight`` have columns
    ``[f_j - f_i | f_i | g_i]``.
    """

    def __init__(
        self,
        c_in: int,
        c_out: int,
        c_center: int = 0,
        share_direction: bool = False,
        negative_slope: float = 0.2,
        point_chunk: int = POINT_CHUNK,
    ) -> None:
        super().__init__()
        self.c_in, self.c_out, self.c_center = c_in, c_out, c_center
        self.point_chunk = point_chunk
        self.negative_slope = negative_slope
        c_edge = 2 * c_in + c_center
        self.linear = VNLinear(c_edge, c_out)
        self.direction = VNLinear(c_edge, 1 if share_direction else c_out)
        self.bn = VNBatchNorm(c_out)
        self.compiled_edges = False
        """Run the eval-mode edge block as a compiled kernel (:mod:`so3pose.nn.compiled`)."""

    def forward(self, f: Tensor, idx: Tensor, g: Tensor | None = None) -> Tensor:
        """Edge convolution.

        Args:
            f: ``(B, c_in, 3, N)`` neighbour features.
            idx: ``(B, N, k)`` neighbour indices (the kNN graph).
            g: ``(B, c_center, 3, N)`` per-point extra vectors, or None when ``c_center == 0``.

        Returns:
            ``(B, c_out, 3, N)`` features, mean-pooled over the k neighbours.
        """
        check_vn(f, self.c_in, "f")
        c = self.c_in
        w = torch.cat([self.linear.weight, self.direction.weight], dim=0)  # (c_out + c_dir, c_e)
        w_nbr = w[:, :c]
        w_ctr = w[:, c : 2 * c] - w_nbr
        centre = f
        if self.c_center:
            if g is None:
                raise So3poseError(f"VNEdgeConv: expected {self.c_center} centre channels g")
            check_vn(g, self.c_center, "g")
            centre = torch.cat([f, g], dim=1)
            w_ctr = torch.cat([w_ctr, w[:, 2 * c :]], dim=1)
        nbr = _mix(w_nbr, f)  # (B, c_out + c_dir, 3, N), gathered per neighbour below
        ctr = _mix(w_ctr, centre)
        n = f.shape[-1]
        chunk = max(32, self.point_chunk // f.shape[0])
        if self.bn.bn.training or n <= chunk:
            return self._edges(nbr, ctr, idx)
        # BatchNorm with running statistics is elementwise: process the points in chunks,
        # which keeps the (B, C, 3, chunk, k) tensors in cache (faster) and bounds the memory.
        parts = [
            self._edges(nbr, ctr[..., s : s + chunk], idx[:, s : s + chunk])
            for s in range(0, n, chunk)
        ]
        return torch.cat(parts, dim=-1)

    def _edges(self, nbr: Tensor, ctr: Tensor, idx: Tensor) -> Tensor:
        """Edge features of the points ``idx`` refers to -> pooled ``(B, c_out, 3, M)``."""
        if self.compiled_edges and not self.bn.bn.training:
            out = compiled.run_vn_edges(self, nbr, ctr, idx)
            if out is not None:
                return out
        both = gather_neighbors(nbr, idx) + ctr.unsqueeze(-1)  # (B, c_out + c_dir, 3, M, k)
        q, d = both.split([self.c_out, both.shape[1] - self.c_out], dim=1)
        return vn_bn_leaky_relu(q, d, self.bn.bn, self.negative_slope, mean_last=True)


class VNPointEncoder(nn.Module):
    """SO(3)-equivariant VN-DGCNN point encoder: centred points -> ``F_equi (B, Cv, 3, N)``.

    Args:
        k: neighbours per point (including the point itself); clipped to N.
        channels: vector channels of the edge-convolution stages.
        use_normals: add the point normal as a centre vector channel in stage 1.
        global_feature: append a global feature (VN block on the concatenated stages, mean over
            the points) to every point.
        global_channels: channels of the global feature (default ``channels[-1]``).
        global_pool: ``"scene"``: the global feature is the mean over all points (one vector
            list per cloud); ``"region"``: the mean over each point's graph neighbourhood (every
            ``region_step``-th of its ``graph_k`` nearest points), a per-point context that
            covers an object rather than the whole scene. Both are equivariant.
        region_step: column step of the region mean (see ``global_pool``).
        share_direction: share the leaky-ReLU direction across channels (cheaper).
        input_scale: the points are multiplied by this factor first (default 10: decimetres),
            so that neighbour offsets are large compared with the EPS guard of the VN layers.
            A scalar factor does not affect equivariance.
        chunk_size: query chunk of the brute-force kNN (memory ``B * chunk_size * N``).
        knn_method: ``"auto"`` (cKDTree on CPU, chunked brute force elsewhere), ``"brute"``
            or ``"kdtree"``; see :func:`so3pose.nn.knn.knn_indices`.
        point_chunk: eval-mode chunking of the edge convolutions (see :class:`VNEdgeConv`).
        dilations: per stage, the step of the dilated kNN graph (stage s uses every
            ``dilations[s]``-th of the ``k * dilations[s]`` nearest points: the same number of
            edges over a larger neighbourhood); default all 1. The kNN graph must then hold
            ``graph_k = k * max(dilations)`` neighbours.

    Attributes:
        out_channels: ``Cv = sum(channels) + global_channels`` (without the global part when
            ``global_feature`` is False).
        graph_k: neighbours per point the kNN graph must hold (``k * max(dilations)``).

    Convention: equivariant about the origin: pass centred points (the model subtracts the
    per-sample mean). Rotating points and normals by R rotates every vector of ``F_equi`` by R.
    """

    def __init__(
        self,
        k: int = 16,
        channels: tuple[int, ...] = (16, 32, 32),
        use_normals: bool = True,
        global_feature: bool = True,
        global_channels: int | None = None,
        share_direction: bool = False,
        input_scale: float = 10.0,
        chunk_size: int = 1024,
        knn_method: str = "auto",
        point_chunk: int = POINT_CHUNK,
        dilations: tuple[int, ...] | None = None,
        global_pool: str = "scene",
        region_step: int = 2,
    ) -> None:
        super().__init__()
        if k < 1 or not channels or min(channels) < 1:
            raise So3poseError(f"VNPointEncoder: bad k={k} or channels={channels}")
        check_global_pool(global_pool, region_step, "VNPointEncoder")
        self.global_pool, self.region_step = global_pool, region_step
        self.k, self.channels = k, tuple(channels)
        self.dilations = check_dilations(dilations, len(self.channels), "VNPointEncoder")
        self.graph_k = k * max(self.dilations)
        self.use_normals, self.global_feature = use_normals, global_feature
        self.input_scale, self.chunk_size = input_scale, chunk_size
        self.knn_method = knn_method
        stages = []
        c_prev, c_center = 1, (1 if use_normals else 0)
        for c in self.channels:
            stages.append(VNEdgeConv(c_prev, c, c_center, share_direction, point_chunk=point_chunk))
            c_prev, c_center = c, 0
        self.stages = nn.ModuleList(stages)
        c_local = sum(self.channels)
        self.global_channels = (global_channels or self.channels[-1]) if global_feature else 0
        self.global_block = (
            VNLinearLeakyReLU(c_local, self.global_channels, share_direction=share_direction)
            if global_feature
            else None
        )
        self.out_channels = c_local + self.global_channels

    def forward(
        self, points: Tensor, normals: Tensor | None = None, knn_idx: Tensor | None = None
    ) -> Tensor:
        """Encode a batch of centred point clouds.

        Args:
            points: ``(B, N, 3)`` centred points, metres (any frame).
            normals: ``(B, N, 3)`` unit normals in the same frame; required when
                ``use_normals`` (ignored otherwise).
            knn_idx: optional precomputed ``(B, N, k')`` neighbour indices of ``points``
                (``k' = graph_k`` unless N is smaller).

        Returns:
            ``F_equi``: ``(B, out_channels, 3, N)`` equivariant per-point features.
        """
        check_points(points, "points")
        b, n, _ = points.shape
        if knn_idx is None:
            knn_idx = knn_indices(points, min(self.graph_k, n), self.chunk_size, self.knn_method)
        elif knn_idx.dim() != 3 or knn_idx.shape[:2] != (b, n):
            raise So3poseError(f"knn_idx must have shape ({b}, {n}, k), got {tuple(knn_idx.shape)}")
        x = (points * self.input_scale).transpose(1, 2).unsqueeze(1)  # (B, 1, 3, N)
        g = None
        if self.use_normals:
            if normals is None:
                raise So3poseError("VNPointEncoder: normals are required (use_normals=True)")
            check_points(normals, "normals", b, n)
            g = normals.to(x.dtype).transpose(1, 2).unsqueeze(1)
        feats = []
        f = x
        for stage, d in zip(self.stages, self.dilations, strict=True):
            f = stage(f, dilated(knn_idx, self.k, d), g)
            g = None
            feats.append(f)
        local = torch.cat(feats, dim=1)
        if self.global_block is None:
            return local
        glob = self.global_block(local)  # (B, Cg, 3, N)
        if self.global_pool == "region":
            region = gather_neighbors(glob, knn_idx[:, :, :: self.region_step])  # (B,Cg,3,N,r)
            return torch.cat([local, region.mean(dim=-1)], dim=1)
        glob = glob.mean(dim=-1, keepdim=True)  # (B, Cg, 3, 1)
        return torch.cat([local, glob.expand(-1, -1, -1, n)], dim=1)
