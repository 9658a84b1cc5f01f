"""Fused inference kernels of the VN edge convolution (``torch.compile``), an opt-in.

In eval mode a :class:`so3pose.nn.vn_encoder.VNEdgeConv` is a chain of elementwise operations
over its ``(B, C, 3, M, k)`` edge tensor: the centre term added to the gathered neighbours,
three dot products over xyz, batch norm of the norms (running statistics), the leaky ReLU's
projection and the mean over the neighbours. Eager PyTorch makes one pass over memory for each;
:func:`vn_edges_eval` written as one function and compiled by TorchInductor runs them as a few
fused loops. :func:`compile_edge_convs` switches a model's VN edge convolutions to it
(``--compile`` of ``predict`` / ``evaluate``, :meth:`so3pose.Estimator.compile`).

Costs: Inductor needs a C++ compiler on the machine; the first frames pay the compilation (about
10 s per new input shape on a 2-core CPU, twice before the shapes are treated as dynamic; the
compiled code is cached on disk for later processes). Where compiling fails, the layers run
eagerly again after one warning. Values agree with the eager layer to float rounding.
Training is never compiled.
"""

import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from so3pose.nn.knn import gather_neighbors
from so3pose.nn.vn_layers import EPS

__all__ = ["compile_edge_convs", "vn_edges_eval"]

_STATE: dict[str, Any] = {"kernel": None, "failed": False}


def vn_edges_eval(
    nbr: Tensor,
    ctr: Tensor,
    idx: Tensor,
    c_out: int,
    running_mean: Tensor,
    running_var: Tensor,
    weight: Tensor | None,
    bias: Tensor | None,
    bn_eps: float,
    negative_slope: float,
) -> Tensor:
    """The eval-mode edge block of ``VNEdgeConv`` as one function (what is compiled).

    Args:
        nbr: ``(B, c_out + c_dir, 3, N)`` neighbour terms of the feature and direction
            channels; ctr: ``(B, c_out + c_dir, 3, M)`` centre terms; idx: ``(B, M, k)``.
        c_out: feature channels (the rest are directions: ``c_out`` or 1 shared).
        running_mean, running_var, weight, bias, bn_eps: the norms' ``BatchNorm1d(c_out)``.
        negative_slope: leak of the vector leaky ReLU.

    Returns:
        ``(B, c_out, 3, M)``: ``mean_j leaky_d(BN(q_ij))`` as ``so3pose.nn.vn_layers``.
    """
    both = gather_neighbors(nbr, idx) + ctr.unsqueeze(-1)  # (B, c_out + c_dir, 3, M, k)
    q, d = both[:, :c_out], both[:, c_out:]
    qq, qd, dd = (q * q).sum(2), (q * d).sum(2), (d * d).sum(2)  # (B, c, M, k)
    norm = torch.sqrt(qq + EPS)
    scale = torch.rsqrt(running_var + bn_eps)
    if weight is not None:
        scale = scale * weight
    shift = -running_mean * scale
    if bias is not None:
        shift = shift + bias
    r = (norm * scale[:, None, None] + shift[:, None, None]) / norm
    dot = r * qd
    coef = torch.where(dot < 0, dot / (dd + EPS), 0.0) * (1.0 - negative_slope)
    return (r.unsqueeze(2) * q - coef.unsqueeze(2) * d).mean(-1)


def _kernel() -> Callable[..., Tensor]:
    if _STATE["kernel"] is None:
        _STATE["kernel"] = torch.compile(vn_edges_eval, dynamic=True)
    return _STATE["kernel"]


def run_vn_edges(layer: Any, nbr: Tensor, ctr: Tensor, idx: Tensor) -> Tensor | None:
    """The compiled block for ``layer`` (a VNEdgeConv in eval mode), or None where compiling
    failed once in this process (the caller then runs its eager path)."""
    if _STATE["failed"]:
        return None
    bn = layer.bn.bn
    try:
        return _kernel()(nbr, ctr, idx, layer.c_out, bn.running_mean, bn.running_var,
                         bn.weight, bn.bias, bn.eps, layer.negative_slope)  # fmt: skip
    except Exception as e:  # noqa: BLE001 - any toolchain failure: fall back to eager
        _STATE["failed"] = True
        first = str(e).strip().splitlines()[0][:200] if str(e).strip() else ""
        warnings.warn(f"--compile: torch.compile failed ({type(e).__name__}: {first}); "
                      "the edge convolutions run eagerly", stacklevel=2)  # fmt: skip
        return None


def compile_edge_convs(module: nn.Module) -> int:
    """Switch every VN edge convolution inside ``module`` to the compiled eval kernel (its
    training passes stay eager); returns how many were switched."""
    n = 0
    for m in module.modules():
        if hasattr(m, "compiled_edges"):
            setattr(m, "compiled_edges", True)  # noqa: B010 - any module with the switch
            n += 1
    return n
