"""Non-equivariant baseline point encoder (DGCNN style), a drop-in for :class:`VNPointEncoder`.

Same constructor arguments, same ``forward(points, normals, knn_idx)`` and the same output shape
``(B, Cv, 3, N)``, but built from ordinary scalar layers (linear + BatchNorm + LeakyReLU on edge
features, max over neighbours), so it is *not* rotation equivariant: it is the ablation of the
paper's "non-equivariant point encoder of similar size". Its scalar output ``(B, 3 Cv, N)`` is
simply reshaped to ``(B, Cv, 3, N)``; those "vectors" do not rotate with the input.

Size: with the default ``width=3`` every stage has as many floats per point as the VN encoder
(one vector channel = 3 scalars). A VN weight is shared by x, y and z, so this baseline has about
4-5x the encoder parameters (e.g. ~50k vs ~12k at the defaults); next to the 2D backbone
(ResNet-18: 11M) the two full models have nearly the same size. A smaller ``width`` adds a final
1x1 projection to ``3 Cv`` channels.
"""

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from so3pose.errors import So3poseError
from so3pose.nn.knn import dilated, gather_neighbors, knn_indices, max_over_neighbors
from so3pose.nn.vn_encoder import check_dilations, check_global_pool, check_points

__all__ = ["EdgeConv", "PointEncoderBaseline"]


class EdgeConv(nn.Module):
    """Scalar edge convolution: ``max_j LeakyReLU(BN(W [f_j - f_i; f_i; g_i]))``.

    Shapes: f ``(B, c_in, N)``, g ``(B, c_center, N)`` or None, idx ``(B, N, k)`` ->
    ``(B, c_out, N)``.
    """

    def __init__(self, c_in: int, c_out: int, c_center: int = 0, negative_slope: float = 0.2):
        super().__init__()
        self.c_in, self.c_out, self.c_center = c_in, c_out, c_center
        self.negative_slope = negative_slope
        self.weight = nn.Parameter(torch.empty(c_out, 2 * c_in + c_center))
        nn.init.kaiming_uniform_(self.weight, a=negative_slope)
        self.bn = nn.BatchNorm2d(c_out)

    def forward(self, f: Tensor, idx: Tensor, g: Tensor | None = None) -> Tensor:
        c = self.c_in
        w_nbr = self.weight[:, :c]
        w_ctr = self.weight[:, c : 2 * c] - w_nbr
        centre = f
        if self.c_center:
            if g is None:
                raise So3poseError(f"EdgeConv: expected {self.c_center} centre channels g")
            centre = torch.cat([f, g], dim=1)
            w_ctr = torch.cat([w_ctr, self.weight[:, 2 * c :]], dim=1)
        bn = self.bn
        if not self.training and bn.running_mean is not None and bn.running_var is not None:
            # Running statistics: BN is y = a e + b per channel. max_j(a e_j) is a max_j e_j
            # for a >= 0 and a min_j e_j for a < 0, exactly what max_j LeakyReLU(a e_j + b)
            # needs (LeakyReLU increases), and the centre term is the same for every j: with a
            # folded into the weights, the edges need one gather and one max, no other pass.
            a = bn.running_var.add(bn.eps).rsqrt()
            if bn.weight is not None:
                a = a * bn.weight
            b = -bn.running_mean * a
            if bn.bias is not None:
                b = b + bn.bias
            nbr = max_over_neighbors(torch.matmul(a[:, None] * w_nbr, f), idx)
            ctr = torch.matmul(a[:, None] * w_ctr, centre) + b[:, None]
            return F.leaky_relu(nbr + ctr, self.negative_slope)
        edge = gather_neighbors(torch.matmul(w_nbr, f), idx)  # (B, c_out, N, k)
        edge = edge + torch.matmul(w_ctr, centre).unsqueeze(-1)
        edge = F.leaky_relu(bn(edge), self.negative_slope)
        return edge.amax(dim=-1)


class PointEncoderBaseline(nn.Module):
    """Non-equivariant DGCNN-style encoder with the interface of :class:`VNPointEncoder`.

    Args:
        k, channels, use_normals, global_feature, global_channels, input_scale, chunk_size,
            knn_method, dilations, global_pool, region_step: as
            in :class:`VNPointEncoder` (``channels`` counts vector channels; the scalar widths
            are ``width * channels``).
        share_direction: accepted for interface compatibility, unused.
        width: scalar channels per vector channel of the VN encoder (3: same floats per point).

    Attributes:
        out_channels: ``Cv``, equal to that of ``VNPointEncoder`` with the same arguments.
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
        width: int = 3,
        dilations: tuple[int, ...] | None = None,
        global_pool: str = "scene",
        region_step: int = 2,
    ) -> None:
        super().__init__()
        if k < 1 or not channels or min(channels) < 1 or width < 1:
            raise So3poseError(f"PointEncoderBaseline: bad k={k}, channels={channels}, width")
        del share_direction
        self.k, self.channels = k, tuple(channels)
        self.dilations = check_dilations(dilations, len(self.channels), "PointEncoderBaseline")
        self.graph_k = k * max(self.dilations)
        check_global_pool(global_pool, region_step, "PointEncoderBaseline")
        self.global_pool, self.region_step = global_pool, region_step
        self.use_normals, self.global_feature = use_normals, global_feature
        self.input_scale, self.chunk_size = input_scale, chunk_size
        self.knn_method = knn_method
        widths = [width * c for c in self.channels]
        stages = []
        c_prev, c_center = 3, (3 if use_normals else 0)
        for c in widths:
            stages.append(EdgeConv(c_prev, c, c_center))
            c_prev, c_center = c, 0
        self.stages = nn.ModuleList(stages)
        self.global_channels = (global_channels or self.channels[-1]) if global_feature else 0
        s_local, s_glob = sum(widths), width * self.global_channels
        self.global_mlp = (
            nn.Sequential(
                nn.Conv1d(s_local, s_glob, 1, bias=False),
                nn.BatchNorm1d(s_glob),
                nn.LeakyReLU(0.2),
            )
            if global_feature
            else None
        )
        self.out_channels = sum(self.channels) + self.global_channels
        s_out = s_local + s_glob
        self.project = (
            nn.Conv1d(s_out, 3 * self.out_channels, 1) if s_out != 3 * self.out_channels else None
        )

    def forward(
        self, points: Tensor, normals: Tensor | None = None, knn_idx: Tensor | None = None
    ) -> Tensor:
        """``(B, N, 3)`` centred points (+ normals) -> ``(B, out_channels, 3, N)`` features."""
        check_points(points, "points")
        b, n, _ = points.shape
        if knn_idx is None:
            knn_idx = knn_indices(points, min(self.graph_k, n), self.chunk_size, self.knn_method)
        elif knn_idx.dim() != 3 or knn_idx.shape[:2] != (b, n):
            raise So3poseError(f"knn_idx must have shape ({b}, {n}, k), got {tuple(knn_idx.shape)}")
        f = (points * self.input_scale).transpose(1, 2)  # (B, 3, N)
        g = None
        if self.use_normals:
            if normals is None:
                raise So3poseError("PointEncoderBaseline: normals are required (use_normals=True)")
            check_points(normals, "normals", b, n)
            g = normals.to(f.dtype).transpose(1, 2)
        feats = []
        for stage, d in zip(self.stages, self.dilations, strict=True):
            f = stage(f, dilated(knn_idx, self.k, d), g)
            g = None
            feats.append(f)
        out = torch.cat(feats, dim=1)
        if self.global_mlp is not None:
            glob = self.global_mlp(out)  # (B, C, N)
            if self.global_pool == "region":
                glob = gather_neighbors(glob, knn_idx[:, :, :: self.region_step]).amax(dim=-1)
            else:
                glob = glob.amax(dim=-1, keepdim=True).expand(-1, -1, n)
            out = torch.cat([out, glob], dim=1)
        if self.project is not None:
            out = self.project(out)
        return out.reshape(b, self.out_channels, 3, n)
