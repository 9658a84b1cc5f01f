"""Per-instance (stage-2) keypoint networks on object-centred crops (:mod:`so3pose.data.crops`).

Both map a crop ``(points, normals, rgb, class)`` to per-point keypoint offsets
``(B, K + 1, N, 3)`` (point minus keypoint, metres, the crop's camera axes) and are exactly
SO(3)-equivariant: rotating the points and normals by R rotates every offset by R (colours and
the class are invariant inputs). Translation is removed upstream (the crop is centred on its own
mean), so ``points`` must be centred.

- :class:`CropVNNet` (candidate "vn"): VN encoder -> E2I invariant features, fused with a
  per-point colour feature and the class one-hot -> strictly equivariant offset head
  (DESIGN.md's stage 2).
- :class:`CropCanonNet` (candidate "canon"): a small VN network predicts one equivariant frame
  per crop (two vectors, mean-pooled over the points, Gram-Schmidt orthonormalised); the crop is
  rotated into that frame, where a plain (non-equivariant) EdgeConv encoder and head predict the
  offsets, which are rotated back. Equivariant because the canonical coordinates are invariant.
"""

from typing import Any

import torch
from torch import Tensor, nn

from so3pose.errors import So3poseError
from so3pose.nn.baseline import PointEncoderBaseline
from so3pose.nn.e2i import E2ILayer, gram_schmidt_frame
from so3pose.nn.heads import EquivariantOffsetHead, OffsetHead
from so3pose.nn.knn import knn_indices
from so3pose.nn.vn_encoder import VNPointEncoder
from so3pose.nn.vn_layers import VNLinear

__all__ = ["CANDIDATES", "CropCanonNet", "CropVNNet", "make_crop_net"]


def _rgb_net(c_rgb: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(3, c_rgb, 1), nn.ReLU(), nn.Conv1d(c_rgb, c_rgb, 1))


def _class_onehot(cls: Tensor, n_classes: int, n: int, dtype: torch.dtype) -> Tensor:
    """(B,) class indices -> (B, n_classes, n) one-hot per point (a comparison: exports to ONNX
    as ``Equal``, the same values as ``F.one_hot``)."""
    classes = torch.arange(n_classes, device=cls.device)
    return (cls[:, None] == classes).to(dtype)[:, :, None].expand(-1, -1, n)


def _check_inputs(points: Tensor, normals: Tensor, rgb: Tensor, cls: Tensor, n_cls: int) -> None:
    if points.dim() != 3 or points.shape[-1] != 3:
        raise So3poseError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    if normals.shape != points.shape or rgb.shape != points.shape:
        raise So3poseError(
            f"normals {tuple(normals.shape)} and rgb {tuple(rgb.shape)} must match points "
            f"{tuple(points.shape)}"
        )
    if cls.shape != points.shape[:1]:
        raise So3poseError(f"cls must be (B,) = ({points.shape[0]},), got {tuple(cls.shape)}")
    if len(cls) and (int(cls.min()) < 0 or int(cls.max()) >= n_cls):
        raise So3poseError(f"cls: class indices must be in [0, {n_cls}), got {cls.tolist()}")


class _CropNet(nn.Module):
    """What both crop networks share: input checks and the kNN graph, then :meth:`offsets`."""

    n_classes: int
    n_out: int
    enc: Any  # a point encoder with ``graph_k`` (VNPointEncoder, PointEncoderBaseline)

    def forward(self, points: Tensor, normals: Tensor, rgb: Tensor, cls: Tensor) -> Tensor:
        """(B, N, 3) centred points, normals, colours; (B,) class -> (B, n_out, N, 3) offsets."""
        _check_inputs(points, normals, rgb, cls, self.n_classes)
        return self.offsets(points, normals, rgb, cls, knn_indices(points, self.knn_k(points)))

    def knn_k(self, points: Tensor) -> int:
        """Neighbours of the kNN graph of ``points (B, N, 3)``: ``min(k, N)``."""
        return min(self.enc.graph_k, points.shape[1])

    def offsets(
        self, points: Tensor, normals: Tensor, rgb: Tensor, cls: Tensor, knn_idx: Tensor
    ) -> Tensor:
        """:meth:`forward` without input checks, the kNN graph ``(B, N, k)`` of ``points`` given
        (the function the ONNX export traces: :func:`so3pose.export.export_crop_onnx`)."""
        raise NotImplementedError


class CropVNNet(_CropNet):
    """VN encoder + E2I + colour/class fusion + strictly equivariant offset head.

    Args:
        n_classes: number of object classes (the class index of a crop is an input).
        n_out: K + 1 offset vectors per point.
        channels: VN encoder widths.
        k: neighbours of the kNN graph.
        c_inv: invariant channels of the E2I layer.
        c_rgb: channels of the per-point colour feature.
        hidden: hidden width of the head's weight network.
    """

    def __init__(
        self,
        n_classes: int,
        n_out: int,
        channels: tuple[int, ...] = (24, 48, 48),
        k: int = 16,
        c_inv: int = 64,
        c_rgb: int = 16,
        hidden: int = 128,
    ) -> None:
        super().__init__()
        self.n_classes, self.n_out = n_classes, n_out
        self.enc = VNPointEncoder(k=k, channels=channels, use_normals=True)
        self.e2i = E2ILayer(self.enc.out_channels, c_inv)
        self.rgb = _rgb_net(c_rgb)
        self.head = EquivariantOffsetHead(
            c_inv + c_rgb + n_classes, self.enc.out_channels, n_out, hidden
        )

    def offsets(
        self, points: Tensor, normals: Tensor, rgb: Tensor, cls: Tensor, knn_idx: Tensor
    ) -> Tensor:
        """Offsets ``(B, n_out, N, 3)`` (:meth:`_CropNet.offsets`)."""
        f = self.enc(points, normals, knn_idx=knn_idx)
        onehot = _class_onehot(cls, self.n_classes, points.shape[1], points.dtype)
        s = torch.cat([self.e2i(f), self.rgb(rgb.transpose(1, 2)), onehot], 1)
        return self.head(s, f)


class CropCanonNet(_CropNet):
    """Equivariant canonical frame + plain EdgeConv keypoint network in that frame.

    Frame: a VN encoder (``frame_channels``, no global feature) -> mean over the points ->
    ``VNLinear(C, 2)`` -> two vectors -> Gram-Schmidt -> a rotation ``U (B, 3, 3)`` whose rows
    rotate with the input. Canonical points ``U p`` (and normals) are invariant; the baseline
    encoder + plain offset head (fused with colour and class) predict offsets ``o_c`` there;
    the output is ``U^T o_c``.

    Args:
        n_classes, n_out: as :class:`CropVNNet`.
        channels: widths of the baseline encoder (vector-channel count, as the VN encoder's).
        frame_channels: widths of the frame network.
        k, c_rgb, hidden: as :class:`CropVNNet`.
    """

    def __init__(
        self,
        n_classes: int,
        n_out: int,
        channels: tuple[int, ...] = (24, 48, 48),
        frame_channels: tuple[int, ...] = (8, 16),
        k: int = 16,
        c_rgb: int = 16,
        hidden: int = 128,
    ) -> None:
        super().__init__()
        self.n_classes, self.n_out = n_classes, n_out
        self.frame_enc = VNPointEncoder(
            k=k, channels=frame_channels, use_normals=True, global_feature=False
        )
        self.frame_out = VNLinear(self.frame_enc.out_channels, 2)
        self.enc = PointEncoderBaseline(k=k, channels=channels, use_normals=True)
        self.rgb = _rgb_net(c_rgb)
        self.head = OffsetHead(3 * self.enc.out_channels + c_rgb + n_classes, n_out, hidden)

    def frame(self, points: Tensor, normals: Tensor, knn_idx: Tensor) -> Tensor:
        """(B, 3, 3) orthonormal frames, rows = axes (camera coordinates), equivariant."""
        f = self.frame_enc(points, normals, knn_idx=knn_idx).mean(-1)  # (B, C, 3)
        v = self.frame_out(f.unsqueeze(-1))  # (B, 2, 3, 1)
        v = torch.cat([v, torch.zeros_like(v[:, :1])], 1)  # the third vector is not used
        return gram_schmidt_frame(v)[..., 0]  # (B, 3, 3)

    def offsets(
        self, points: Tensor, normals: Tensor, rgb: Tensor, cls: Tensor, knn_idx: Tensor
    ) -> Tensor:
        """Offsets ``(B, n_out, N, 3)``; the kNN graph of ``points`` serves the canonical points
        too (distances are the same in any frame)."""
        u = self.frame(points, normals, knn_idx)
        p_c, n_c = points @ u.transpose(1, 2), normals @ u.transpose(1, 2)  # rows: U p
        f = self.enc(p_c, n_c, knn_idx=knn_idx).flatten(1, 2)
        onehot = _class_onehot(cls, self.n_classes, points.shape[1], points.dtype)
        o_c = self.head(torch.cat([f, self.rgb(rgb.transpose(1, 2)), onehot], 1))
        return o_c @ u[:, None]  # U^T o_c, as rows


class CropPlainNet(CropCanonNet):
    """Baseline: the same EdgeConv network on the crop's camera axes (identity frame).

    Not equivariant: rotating the crop changes its input coordinates. The rotation studies show
    it beside the equivariant candidates.
    """

    def frame(self, points: Tensor, normals: Tensor, knn_idx: Tensor) -> Tensor:
        eye = torch.eye(3, dtype=points.dtype, device=points.device)
        return eye.expand(points.shape[0], 3, 3)


CANDIDATES = {"vn": CropVNNet, "canon": CropCanonNet, "plain": CropPlainNet}


def make_crop_net(candidate: str, n_classes: int, n_out: int) -> nn.Module:
    """The network of a candidate name (``vn`` or ``canon``) with its default widths."""
    if candidate not in CANDIDATES:
        raise So3poseError(
            f"unknown candidate {candidate!r} (expected one of {sorted(CANDIDATES)})"
        )
    return CANDIDATES[candidate](n_classes, n_out)
