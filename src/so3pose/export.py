"""ONNX export of the SO(3)-Pose network (the network only; voting and fitting stay in torch).

The exported graph is :class:`ExportedNetwork`: :meth:`so3pose.models.PoseNet.forward` with the
kNN graph as an *input* instead of being computed inside (the CPU kNN uses scipy's cKDTree,
which no ONNX operator expresses; :mod:`so3pose.runtime_onnx` computes it the same way before
calling the graph). Inputs and outputs (float32, int64)::

    rgb      (B, 3, H, W)  float32 in [0, 1]       seg_logits (B, n_cls + 1, N)
    points   (B, N, 3)     camera frame, metres     kp_ofst    (B, K, N, 3)  metres
    normals  (B, N, 3)                              ctr_ofst   (B, 1, N, 3)  metres
    pix_idx  (B, N)        int64 flat v * W + u
    knn_idx  (B, N, k)     int64, of the centred points (``so3pose.nn.knn.knn_indices``)

The batch size and N are dynamic axes; the image size ``H x W`` is fixed at export (ONNX has no
adaptive average pooling for bins that do not divide the map: the pyramid pooling's pools are
exported as the equivalent products with fixed averaging matrices, see
:class:`MatrixAdaptiveAvgPool2d`), and recorded with the model config, the
object ids and the source checkpoint in the ONNX metadata (``so3pose`` key, JSON).

Stage 2 (:mod:`so3pose.stage2`): the crop network is a second graph, :class:`ExportedCropNetwork`
(:meth:`so3pose.models.crop_nets._CropNet.offsets`, the kNN graph again an input; its neighbour
gathers exported as row gathers like stage 1's), written beside the first as
``<name>.stage2.onnx`` (:func:`stage2_onnx_path`; a stage-2 file with several networks gives
one graph each, ``<name>.stage2.<part>.onnx`` for the parts other than ``main``) by
:func:`export_run` when the run has a stage 2::

    points   (B, N, 3)  crop points minus their mean, metres     offsets (B, K + 1, N, 3) metres
    normals  (B, N, 3)                                           (point minus keypoint)
    rgb      (B, N, 3)  float32 colours in [0, 1]
    cls      (B,)       int64 class index into the stage's object ids
    knn_idx  (B, N, k)  int64, of ``points``

B (the crops of a frame) and N are dynamic. Its metadata names the stage-2 file it came from and
that file's SHA-256, so that a re-trained stage 2 is not run with a stale graph.
"""

import contextlib
import copy
import hashlib
import json
import math
import os
import warnings
from pathlib import Path
from typing import Any, cast

import torch
from torch import Tensor, nn

from so3pose.errors import So3poseError
from so3pose.stage2 import MAIN_PART

INPUT_NAMES = ("rgb", "points", "normals", "pix_idx", "knn_idx")
OUTPUT_NAMES = ("seg_logits", "kp_ofst", "ctr_ofst")
CROP_INPUT_NAMES = ("points", "normals", "rgb", "cls", "knn_idx")
CROP_OUTPUT_NAMES = ("offsets",)
CROP_KIND = "crop-network"
"""``kind`` in the metadata of a crop-network export."""
DEFAULT_OPSET = 17
METADATA_KEY = "so3pose"


def adaptive_pool_matrix(n_in: int, n_out: int) -> Tensor:
    """(n_out, n_in) averaging matrix of 1-D adaptive average pooling (as PyTorch's bins).

    Bin ``i`` averages inputs ``floor(i n_in / n_out) <= j < ceil((i + 1) n_in / n_out)``.
    """
    m = torch.zeros(n_out, n_in, dtype=torch.float64)
    for i in range(n_out):
        lo, hi = (i * n_in) // n_out, math.ceil((i + 1) * n_in / n_out)
        m[i, lo:hi] = 1.0 / (hi - lo)
    return m


class MatrixAdaptiveAvgPool2d(nn.Module):
    """``nn.AdaptiveAvgPool2d`` as ``P_h @ x @ P_w^T`` (exportable for any fixed input size).

    Args:
        output_size: ``int`` or ``(h, w)`` output bins (``None`` entries are not supported).
    """

    def __init__(self, output_size: Any) -> None:
        super().__init__()
        size = (output_size, output_size) if isinstance(output_size, int) else output_size
        if any(s is None for s in size):
            raise So3poseError("MatrixAdaptiveAvgPool2d: None output sizes are not supported")
        self.output_size = (int(size[0]), int(size[1]))

    def forward(self, x: Tensor) -> Tensor:
        """(B, C, H, W) -> (B, C, h, w); H, W become constants of a traced graph."""
        ph = adaptive_pool_matrix(int(x.shape[-2]), self.output_size[0]).to(x.dtype)
        pw = adaptive_pool_matrix(int(x.shape[-1]), self.output_size[1]).to(x.dtype)
        return torch.matmul(torch.matmul(ph, x), pw.t())


def gather_neighbors_rows(x: Tensor, idx: Tensor) -> Tensor:
    """:func:`so3pose.nn.knn.gather_neighbors` as a row gather (same values, exact).

    ``torch.gather`` exports as ONNX ``GatherElements`` with an index tensor expanded to the
    full output size (int64, channels x M x k); gathering whole rows of the transposed features
    (``index_select`` -> ONNX ``Gather``) then transposing back is cheaper in ONNX Runtime.

    Args:
        x: ``(B, ..., N)`` features, point axis last; idx: ``(B, M, k)`` indices into N.

    Returns:
        ``(B, ..., M, k)``.
    """
    b, n = x.shape[0], x.shape[-1]
    m, kk = idx.shape[1], idx.shape[2]
    mid = x.shape[1:-1]
    rows = x.reshape(b, -1, n).transpose(1, 2).reshape(b * n, -1)  # (B N, C)
    offset = (torch.arange(b, device=idx.device) * n).view(b, 1, 1)
    out = rows.index_select(0, (idx + offset).reshape(-1))  # (B M k, C)
    return out.reshape(b, m * kk, -1).transpose(1, 2).reshape(b, *mid, m, kk)


def exportable_copy(model: nn.Module) -> nn.Module:
    """A deep copy of ``model`` (eval mode) prepared for tracing, computing the same function.

    - adaptive average pools -> :class:`MatrixAdaptiveAvgPool2d` (ONNX lacks them);
    - the eval-mode point chunking of the edge convolutions is turned off: a traced Python loop
      over chunks would fix N, and N is a dynamic axis of the export.

    The neighbour gather is swapped while tracing (:func:`export_onnx`).
    """
    model = copy.deepcopy(model).eval()
    for parent in list(model.modules()):
        if hasattr(parent, "point_chunk"):
            setattr(parent, "point_chunk", 1 << 62)  # noqa: B010
        for name, child in list(parent.named_children()):
            if isinstance(child, nn.AdaptiveAvgPool2d):
                setattr(parent, name, MatrixAdaptiveAvgPool2d(child.output_size))
    return model


@contextlib.contextmanager
def _row_gather():
    """Trace with :func:`gather_neighbors_rows` in place of the point encoders' gather."""
    import so3pose.nn.baseline as baseline
    import so3pose.nn.vn_encoder as vn_encoder

    saved = [(mod, mod.gather_neighbors) for mod in (vn_encoder, baseline)
             if hasattr(mod, "gather_neighbors")]  # fmt: skip
    try:
        for mod, _ in saved:
            mod.gather_neighbors = gather_neighbors_rows  # type: ignore[attr-defined]
        yield
    finally:
        for mod, fn in saved:
            mod.gather_neighbors = fn  # type: ignore[attr-defined]


def model_cfg(model: Any) -> Any:
    """The ``PoseNetConfig`` of a model (So3poseError when it is not a ``PoseNet``)."""
    cfg = getattr(model, "cfg", None)
    if cfg is None or not hasattr(cfg, "k"):
        raise So3poseError(f"expected an so3pose PoseNet, got {type(model).__name__}")
    return cfg


class ExportedNetwork(nn.Module):
    """``PoseNet`` as a pure tensor function (no input checks, kNN given), for tracing.

    Args:
        model: a :class:`so3pose.models.PoseNet` (used in eval mode).
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, rgb: Tensor, points: Tensor, normals: Tensor, pix_idx: Tensor, knn_idx: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The three network outputs, as :meth:`PoseNet.forward` with ``knn_idx`` given."""
        m: Any = self.model
        f_rgb = m.rgb_encoder.features_at(rgb, pix_idx, check=False)  # (B, Cr, N)
        centred = points - points.mean(dim=1, keepdim=True)
        f_equi, f_inv = m.encode_points(centred, normals, knn_idx)
        seg = m.segment(f_rgb, f_equi, f_inv)
        kp, ctr = m.offsets(f_rgb, f_equi, f_inv, centred, seg)
        return seg, kp, ctr


def example_inputs(
    model: nn.Module, n_points: int, image_size: tuple[int, int], batch_size: int = 1, seed=0
) -> tuple[Tensor, ...]:
    """Random inputs of the right shapes and ranges (points ~0.6 m in front of the camera)."""
    g = torch.Generator().manual_seed(seed)
    H, W = image_size
    k = min(int(model_cfg(model).graph_k), n_points)
    points = torch.randn(batch_size, n_points, 3, generator=g) * 0.05
    points += torch.tensor([0.0, 0.0, 0.6])
    normals = torch.nn.functional.normalize(
        torch.randn(batch_size, n_points, 3, generator=g), dim=-1
    )
    from so3pose.nn.knn import knn_indices

    knn = knn_indices(points - points.mean(dim=1, keepdim=True), k)
    return (
        torch.rand(batch_size, 3, H, W, generator=g),
        points,
        normals,
        torch.randint(0, H * W, (batch_size, n_points), generator=g),
        knn,
    )


def export_onnx(
    model: nn.Module,
    path: str | Path,
    n_points: int,
    image_size: tuple[int, int],
    opset: int = DEFAULT_OPSET,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Export the network of a :class:`PoseNet` to an ONNX file (written atomically).

    Args:
        model: the network (put in eval mode; weights as they are).
        path: output ``.onnx`` file.
        n_points: N of the example inputs (the exported N axis is dynamic).
        image_size: ``(H, W)`` of the network's RGB input (fixed in the graph).
        opset: ONNX opset version.
        metadata: extra JSON-serialisable entries for the ``so3pose`` metadata.

    Returns:
        The path written.

    Raises:
        So3poseError: bad sizes, or the exporter failed (message names the file).
    """
    path = Path(path)
    H, W = (int(s) for s in image_size)
    if H < 8 or W < 8 or n_points < 1:
        raise So3poseError(f"export: image size {H}x{W} and points {n_points} are too small")
    if path.parent and not path.parent.exists():
        raise So3poseError(f"--out {path}: folder {path.parent} does not exist")
    model = exportable_copy(model)
    wrapper = ExportedNetwork(model).eval()
    inputs = example_inputs(model, n_points, (H, W))
    dynamic = {
        "rgb": {0: "batch"},
        "points": {0: "batch", 1: "n_points"},
        "normals": {0: "batch", 1: "n_points"},
        "pix_idx": {0: "batch", 1: "n_points"},
        "knn_idx": {0: "batch", 1: "n_points"},
        "seg_logits": {0: "batch", 2: "n_points"},
        "kp_ofst": {0: "batch", 2: "n_points"},
        "ctr_ofst": {0: "batch", 2: "n_points"},
    }
    meta = {
        "image_size": [H, W],
        "k": int(model_cfg(model).graph_k),
        "n_keypoints": int(model_cfg(model).n_keypoints),
        "n_objects": int(model_cfg(model).n_objects),
        "model_name": str(model_cfg(model).name),
        **(metadata or {}),
    }
    names = (INPUT_NAMES, OUTPUT_NAMES)
    return _trace_to_onnx(wrapper, inputs, path, names, dynamic, opset, meta)


def _trace_to_onnx(
    wrapper: nn.Module,
    inputs: tuple[Tensor, ...],
    path: Path,
    names: tuple[tuple[str, ...], tuple[str, ...]],
    dynamic: dict[str, dict[int, str]],
    opset: int,
    meta: dict[str, Any],
) -> Path:
    """Trace ``wrapper`` (row gathers in place) into ``path`` with ``meta`` (atomic write)."""
    import onnx

    tmp = path.with_name(path.name + ".tmp")
    try:
        with warnings.catch_warnings(), torch.no_grad(), _row_gather():
            warnings.simplefilter("ignore")  # tracer warnings on shape-dependent Python code
            torch.onnx.export(
                wrapper,
                inputs,
                str(tmp),
                input_names=list(names[0]),
                output_names=list(names[1]),
                dynamic_axes=dynamic,
                opset_version=opset,
                do_constant_folding=True,
                dynamo=False,
            )
        proto = onnx.load(str(tmp))
        entry = proto.metadata_props.add()
        entry.key, entry.value = METADATA_KEY, json.dumps(meta)
        onnx.save(proto, str(tmp))
        os.replace(tmp, path)
    except So3poseError:
        raise
    except Exception as e:  # noqa: BLE001 - the exporter raises many types
        raise So3poseError(f"export to {path} failed: {type(e).__name__}: {e}") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


class ExportedCropNetwork(nn.Module):
    """A stage-2 crop network as a pure tensor function (no input checks, kNN given).

    Args:
        net: a crop network of :mod:`so3pose.models.crop_nets` (used in eval mode).
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, points: Tensor, normals: Tensor, rgb: Tensor, cls: Tensor, knn_idx: Tensor
    ) -> Tensor:
        """``(B, K + 1, N, 3)`` offsets, as the network's ``forward`` with ``knn_idx`` given."""
        return self.net.offsets(points, normals, rgb, cls, knn_idx)  # type: ignore[operator]


def crop_example_inputs(
    net: nn.Module, n_points: int, batch_size: int = 2, seed: int = 0
) -> tuple[Tensor, ...]:
    """Random crop inputs of the right shapes: centred points of ~5 cm, unit normals, colours,
    class indices, and the points' kNN graph (:data:`CROP_INPUT_NAMES` order)."""
    from so3pose.nn.knn import knn_indices

    g = torch.Generator().manual_seed(seed)
    points = torch.randn(batch_size, n_points, 3, generator=g) * 0.05
    points = points - points.mean(dim=1, keepdim=True)
    normals = nn.functional.normalize(torch.randn(batch_size, n_points, 3, generator=g), dim=-1)
    rgb = torch.rand(batch_size, n_points, 3, generator=g)
    cls = torch.randint(0, int(getattr(net, "n_classes", 1)), (batch_size,), generator=g)
    knn = knn_indices(points, net.knn_k(points))  # type: ignore[operator]
    return points, normals, rgb, cls, knn


def export_crop_onnx(
    net: nn.Module,
    path: str | Path,
    n_points: int = 128,
    opset: int = DEFAULT_OPSET,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Export a stage-2 crop network to an ONNX file (written atomically).

    Args:
        net: the crop network (``vn``, ``canon`` or ``plain``; put in eval mode here).
        path: output ``.onnx`` file.
        n_points: N of the example inputs (the exported N and B axes are dynamic).
        opset: ONNX opset version.
        metadata: extra JSON-serialisable entries for the ``so3pose`` metadata.

    Raises:
        So3poseError: not a crop network, or the exporter failed (message names the file).
    """
    path = Path(path)
    if not callable(getattr(net, "offsets", None)) or not hasattr(net, "enc"):
        raise So3poseError(f"expected an so3pose crop network, got {type(net).__name__}")
    if path.parent and not path.parent.exists():
        raise So3poseError(f"--out {path}: folder {path.parent} does not exist")
    net = exportable_copy(net)
    inputs = crop_example_inputs(net, max(int(n_points), 2))
    per_point = {0: "crops", 1: "n_points"}
    dynamic = {name: per_point for name in ("points", "normals", "rgb", "knn_idx")}
    dynamic.update(cls={0: "crops"}, offsets={0: "crops", 2: "n_points"})
    meta = {
        "kind": CROP_KIND,
        "k": int(cast(Any, net).enc.graph_k),
        "n_classes": int(getattr(net, "n_classes", 0)),
        "n_out": int(getattr(net, "n_out", 0)),
        **(metadata or {}),
    }
    names = (CROP_INPUT_NAMES, CROP_OUTPUT_NAMES)
    wrapper = ExportedCropNetwork(net).eval()
    return _trace_to_onnx(wrapper, inputs, path, names, dynamic, opset, meta)


def stage2_onnx_path(path: str | Path, part: str = MAIN_PART) -> Path:
    """The crop-network file beside a stage-1 export: ``<name>.onnx`` -> ``<name>.stage2.onnx``
    (the part ``main``, as every single-network stage 2), ``<name>.stage2.<part>.onnx`` for the
    other parts of a :class:`so3pose.stage2.CropStages`."""
    path = Path(path)
    suffix = ".stage2.onnx" if part == MAIN_PART else f".stage2.{part}.onnx"
    return path.with_name(path.stem + suffix)


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes (stage-2 files are about a megabyte)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The ``so3pose`` metadata of an exported ONNX file ({} when it has none)."""
    import onnx

    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception as e:  # noqa: BLE001
        raise So3poseError(f"{path}: not a readable ONNX file ({e})") from None
    for entry in proto.metadata_props:
        if entry.key == METADATA_KEY:
            return dict(json.loads(entry.value))
    return {}


def export_run(
    run: str | Path,
    out: str | Path,
    image_size: tuple[int, int] | None = None,
    n_points: int | None = None,
    opset: int = DEFAULT_OPSET,
    stage2: bool = True,
) -> list[Path]:
    """Export the network(s) of a trained run (``so3pose export``).

    Args:
        run: run folder (``checkpoints/best.pt``, else ``last.pt``) or checkpoint file.
        out: output ``.onnx`` path.
        image_size: ``(H, W)`` of the network's RGB input, i.e. the camera image times the
            run's ``image_scale``; default: the model config's ``image_size``.
        n_points: N of the example inputs (default: the run's; N is dynamic anyway).
        opset: ONNX opset.
        stage2: also export the run's stage-2 crop network, when it has one, to
            :func:`stage2_onnx_path` of ``out``.

    Returns:
        The files written: ``out``, then the crop network's when there is one.
    """
    from so3pose.engine.checkpoint import resolve_checkpoint
    from so3pose.estimator import Estimator

    est = Estimator.from_checkpoint(run, device="cpu", stage2=stage2)
    cfg = model_cfg(est.model)
    size = tuple(image_size) if image_size else tuple(cfg.image_size)
    meta = {
        "checkpoint": str(resolve_checkpoint(run)),
        "obj_ids": est.obj_ids,
        "image_scale": est.image_scale,
        "n_points": est.n_points,
    }
    written = [export_onnx(est.model, out, n_points or est.n_points, size, opset, meta)]  # type: ignore[arg-type]
    if est.stage2 is not None:
        source = est.stage2.source
        for part in est.stage2.parts:
            path = stage2_onnx_path(out, part.name)
            written.append(export_crop_stage(part, path, opset, source))
    return written


def export_crop_stage(
    stage: Any, path: str | Path, opset: int = DEFAULT_OPSET, source: Path | None = None
) -> Path:
    """Export the crop network of a :class:`so3pose.stage2.CropStage` (one part of a stage-2
    file), with that file's path and SHA-256 (``source``, default the stage's own), the part's
    name, candidate, object ids and points per crop as metadata."""
    source = source if source is not None else getattr(stage, "source", None)
    meta = {
        "stage2_file": str(source) if source is not None else None,
        "stage2_sha256": file_sha256(source) if source is not None else None,
        "part": stage.name,
        "candidate": stage.candidate,
        "obj_ids": stage.obj_ids,
        "n_points": stage.n_points,
    }
    return export_crop_onnx(stage.net, path, stage.n_points, opset, meta)
