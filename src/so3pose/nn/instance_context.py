"""Object-level context for the offset heads: features pooled over each predicted object.

A point's keypoint offsets depend on its object's rotation, which its local neighbourhood does
not show (a flat face looks the same everywhere). This module gives every point what its whole
object looks like, in an equivariant way:

1. the points are grouped by the predicted class (``argmax`` of the segmentation logits; BOP
   scenes have one instance per object, so a class is an object);
2. per group, the mean of a VN projection of ``F_equi`` (a vector list describing the visible
   part of the object) and the group centroid of the points;
3. each point gets its group's mean vectors and its own position relative to the centroid
   (``x_i - x̄_c``: object-relative geometry that the scene-centred input lacks).

The labels come from rotation-invariant logits and are not differentiated, so rotating the
points rotates every output vector: ``context(R x) = R context(x)``. Background (class 0) is
pooled like any other group.
"""

import torch
from torch import Tensor, nn

from so3pose.nn.vn_layers import VNLinear, check_vn

__all__ = ["InstanceContext"]


class InstanceContext(nn.Module):
    """Per-object pooled VN features and object-relative positions.

    Args:
        c_in: vector channels of ``F_equi``.
        c_out: vector channels of the pooled projection.
        input_scale: factor of the relative positions (10: decimetres, as the VN encoder input).

    Attributes:
        out_channels: ``c_out + 1`` (the pooled channels and the relative position).
    """

    def __init__(self, c_in: int, c_out: int = 32, input_scale: float = 10.0) -> None:
        super().__init__()
        self.project = VNLinear(c_in, c_out)
        self.input_scale = input_scale
        self.out_channels = c_out + 1

    def forward(self, f_equi: Tensor, points: Tensor, seg_logits: Tensor) -> Tensor:
        """Context vectors of every point.

        Args:
            f_equi: (B, C, 3, N) equivariant point features.
            points: (B, N, 3) centred points, metres.
            seg_logits: (B, n_cls + 1, N) segmentation logits (only their argmax is used).

        Returns:
            (B, c_out + 1, 3, N): the mean projected features of the point's predicted object,
            then its position relative to that object's centroid.
        """
        check_vn(f_equi, name="f_equi")
        B, _, _, N = f_equi.shape
        n_groups = seg_logits.shape[1]
        with torch.no_grad():
            labels = seg_logits.argmax(dim=1)  # (B, N)
            member = torch.zeros(B, n_groups, N, dtype=f_equi.dtype, device=f_equi.device)
            member.scatter_(1, labels.unsqueeze(1), 1.0)
            weights = member / member.sum(dim=-1, keepdim=True).clamp(min=1.0)  # (B, G, N)
        g = self.project(f_equi)  # (B, c_out, 3, N)
        x = (points * self.input_scale).transpose(1, 2).unsqueeze(1)  # (B, 1, 3, N)
        both = torch.cat([g, x], dim=1)  # (B, c_out + 1, 3, N)
        group_mean = both @ weights.transpose(1, 2).unsqueeze(1)  # (B, c_out + 1, 3, G)
        per_point = group_mean.gather(
            3, labels.view(B, 1, 1, N).expand(-1, both.shape[1], 3, -1)
        )  # (B, c_out + 1, 3, N): the point's group
        relative = x - per_point[:, -1:]
        return torch.cat([per_point[:, :-1], relative], dim=1)
