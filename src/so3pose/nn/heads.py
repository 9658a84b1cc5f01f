"""Per-point prediction heads: segmentation, offset regression, strictly equivariant offsets.

All heads act point-wise (1x1 ``Conv1d``) on per-point features ``(B, C, N)`` and, as the paper
asks ("to avoid overfitting, we only use two linear layers"), have exactly two linear layers with
batch norm and a ReLU between them.

- :class:`SegHead`: ``(B, C, N) -> (B, n_cls + 1, N)`` logits (class 0 = background).
- :class:`OffsetHead`: the paper's concatenation head, ``(B, C, N) -> (B, K, N, 3)``; it sees the
  flattened equivariant vectors as plain numbers, so it is not equivariant by construction (the
  SO3 loss pushes it towards equivariance).
- :class:`EquivariantOffsetHead`: the strict option of DESIGN §3. Offsets are linear combinations
  of the vectors of ``F_equi`` with weights predicted from rotation-invariant (and RGB) features,
  ``o_k = sum_c w_{c,k} v_c``, so rotating the input points rotates the offsets exactly.
"""

import torch
from torch import Tensor, nn

from so3pose.errors import So3poseError


def _two_layer(c_in: int, hidden: int, c_out: int) -> nn.Sequential:
    """Two point-wise linear layers; batch norm + ReLU between them (robust to input scale)."""
    return nn.Sequential(
        nn.Conv1d(c_in, hidden, 1, bias=False),
        nn.BatchNorm1d(hidden),
        nn.ReLU(inplace=True),
        nn.Conv1d(hidden, c_out, 1),
    )


def _shrink_last_layer(mlp: nn.Sequential, factor: float) -> None:
    """Scale the initial output layer so that offsets start small (metres, targets ~0.1)."""
    last = mlp[-1]
    assert isinstance(last, nn.Conv1d)
    with torch.no_grad():
        last.weight.mul_(factor)
        if last.bias is not None:
            last.bias.mul_(factor)


def _check_features(feat: Tensor, c_in: int, name: str) -> None:
    if feat.dim() != 3 or feat.shape[1] != c_in:
        raise So3poseError(f"{name}: features must be (B, {c_in}, N), got {tuple(feat.shape)}")


class SegHead(nn.Module):
    """Semantic segmentation head (two point-wise linear layers).

    Args:
        c_in: input channels (e.g. ``Cr + Ci`` for ``[F_rgb, F_inv]``).
        n_classes: number of object classes; the output has ``n_classes + 1`` logits (0 = bg).
        hidden: channels of the hidden layer.
    """

    def __init__(self, c_in: int, n_classes: int, hidden: int = 128) -> None:
        super().__init__()
        self.c_in = c_in
        self.mlp = _two_layer(c_in, hidden, n_classes + 1)

    def forward(self, feat: Tensor) -> Tensor:
        """(B, c_in, N) per-point features -> (B, n_classes + 1, N) logits."""
        _check_features(feat, self.c_in, "SegHead")
        return self.mlp(feat)


class OffsetHead(nn.Module):
    """Offset regression from concatenated features (two point-wise linear layers).

    Args:
        c_in: input channels (e.g. ``Cr + 3 Cv`` for ``[F_rgb, F_equi flattened]``).
        n_out: number of offset vectors per point (K keypoints, or 1 for the centre).
        hidden: channels of the hidden layer.
        init_scale: factor applied to the default init of the output layer (small offsets at
            the start of training).
    """

    def __init__(self, c_in: int, n_out: int, hidden: int = 128, init_scale: float = 0.1) -> None:
        super().__init__()
        self.c_in, self.n_out = c_in, n_out
        self.mlp = _two_layer(c_in, hidden, 3 * n_out)
        _shrink_last_layer(self.mlp, init_scale)

    def forward(self, feat: Tensor) -> Tensor:
        """(B, c_in, N) per-point features -> (B, n_out, N, 3) offsets (metres, camera axes)."""
        _check_features(feat, self.c_in, "OffsetHead")
        B, _, N = feat.shape
        return self.mlp(feat).view(B, self.n_out, 3, N).transpose(2, 3)


class EquivariantOffsetHead(nn.Module):
    """Strictly SO(3)-equivariant offsets: invariant weights times equivariant vectors.

    ``o_k(n) = sum_c w_{c,k}(s(n)) v_c(n)`` where ``v_c(n)`` are the ``Cv`` vectors of ``F_equi``
    at point n and the weights come from two point-wise linear layers on invariant features
    ``s`` (``[F_rgb, F_inv]``). If the points rotate by R, ``v_c -> R v_c`` while ``s`` is
    unchanged, so ``o_k -> R o_k`` exactly (translation is removed by centring upstream).

    Args:
        c_scalar: channels of the invariant input features.
        c_vector: ``Cv``, vector channels of ``F_equi``.
        n_out: number of offset vectors per point (K, or 1 for the centre).
        hidden: channels of the hidden layer of the weight network.
        init_scale: factor applied to the default init of the weight network's output layer.
    """

    def __init__(
        self, c_scalar: int, c_vector: int, n_out: int, hidden: int = 128, init_scale: float = 0.1
    ) -> None:
        super().__init__()
        self.c_scalar, self.c_vector, self.n_out = c_scalar, c_vector, n_out
        self.weights = _two_layer(c_scalar, hidden, n_out * c_vector)
        _shrink_last_layer(self.weights, init_scale)

    def forward(self, scalars: Tensor, vectors: Tensor) -> Tensor:
        """Predict equivariant offsets.

        Args:
            scalars: (B, c_scalar, N) rotation-invariant per-point features.
            vectors: (B, Cv, 3, N) equivariant per-point features ``F_equi``.

        Returns:
            (B, n_out, N, 3) offsets (metres, camera axes).
        """
        _check_features(scalars, self.c_scalar, "EquivariantOffsetHead")
        B, _, N = scalars.shape
        if vectors.shape != (B, self.c_vector, 3, N):
            raise So3poseError(
                f"EquivariantOffsetHead: vectors must be (B, {self.c_vector}, 3, N) = "
                f"{(B, self.c_vector, 3, N)}, got {tuple(vectors.shape)}"
            )
        return self.combine(self.weights(scalars).view(B, self.n_out, self.c_vector, N), vectors)

    @staticmethod
    def combine(w: Tensor, vectors: Tensor) -> Tensor:
        """``o[b, k, n] = sum_c w[b, k, c, n] v[b, c, :, n]``: (B,K,C,N), (B,C,3,N) -> (B,K,N,3).

        A broadcast product and a sum over c: about 9x faster on CPU than the equivalent
        ``einsum``, which runs N tiny (K, C) @ (C, 3) matmuls (``benchmarks/run.py`` pair).
        """
        return (w.unsqueeze(3) * vectors.unsqueeze(1)).sum(dim=2).transpose(2, 3)
