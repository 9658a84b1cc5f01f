"""ONNX Runtime backend: the exported network behind the same call as ``PoseNet``.

:class:`OnnxNetwork` takes a Batch dict and returns ``seg_logits``, ``kp_ofst`` and ``ctr_ofst``
as torch tensors, so :class:`so3pose.Estimator` (``predict``, ``evaluate``) runs unchanged on
it: sampling, voting, fitting and ICP stay in numpy/torch, only the network runs in ONNX Runtime.
The kNN graph is computed here exactly as ``PoseNet.forward`` does (:func:`so3pose.nn.knn.
knn_indices` on the centred points) and fed to the graph.

The ONNX file is either given (``so3pose export``; its image size is fixed) or, with
``model=...`` instead of a path, exported on first use for each image size met (kept in a
temporary folder for the life of the object).

A run with a stage 2 (:mod:`so3pose.stage2`) runs its crop network in ONNX Runtime too
(:class:`OnnxCropNetwork`, in place of the torch network of each part of the stage): from
``<name>.stage2.onnx`` (``<name>.stage2.<part>.onnx`` for the parts other than ``main``) beside
a given ``<name>.onnx`` when that file exists (it must come from the run's stage-2 file: same
SHA-256), else exported on first use. Cutting the crops and fitting
their votes stay in numpy/torch.

    >>> est = onnx_estimator("runs/demo")                       # doctest: +SKIP
    >>> est.predict(rgb, depth, K)                              # doctest: +SKIP
"""

import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor, nn

from so3pose.errors import So3poseError
from so3pose.export import (
    CROP_INPUT_NAMES,
    CROP_KIND,
    INPUT_NAMES,
    OUTPUT_NAMES,
    export_crop_onnx,
    export_onnx,
    file_sha256,
    model_cfg,
    read_metadata,
    stage2_onnx_path,
)
from so3pose.nn.knn import knn_indices


def _session(path: Path, threads: int | None):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.intra_op_num_threads = int(threads or torch.get_num_threads())
    opts.inter_op_num_threads = 1
    # Idle workers sleep instead of spinning: on shared cores spinning threads steal the CPU
    # from the one doing the work (2 threads, busy 2-core machine: 369 -> 268 ms for `small`).
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # noqa: BLE001 - onnxruntime raises its own exception types
        raise So3poseError(f"{path}: cannot load the ONNX model ({e})") from None


class _OnCpu:
    """``eval`` and ``to`` of an ``nn.Module``, for networks that run in ONNX Runtime (CPU)."""

    def eval(self):
        """No-op (API parity with ``nn.Module``)."""
        return self

    def to(self, device: Any):
        """ONNX Runtime runs on the CPU here; other devices are refused."""
        if torch.device(device).type != "cpu":
            raise So3poseError("the ONNX backend runs on the CPU only (use --device cpu)")
        return self


class OnnxNetwork(_OnCpu):
    """The SO(3)-Pose network in ONNX Runtime (CPU), called like ``PoseNet``.

    Args:
        path: exported ``.onnx`` file (see :func:`so3pose.export.export_onnx`), or None to
            export ``model`` on first use for each image size.
        model: the torch ``PoseNet`` to export lazily (needed when ``path`` is None).
        threads: intra-op threads of ONNX Runtime (default: ``torch.get_num_threads()``).
        k: kNN neighbours (default: from the file's metadata or ``model.cfg.graph_k``).
    """

    def __init__(
        self,
        path: str | Path | None = None,
        model: nn.Module | None = None,
        threads: int | None = None,
        k: int | None = None,
    ) -> None:
        if path is None and model is None:
            raise So3poseError("OnnxNetwork needs an ONNX file or a model to export")
        self.threads = threads
        self.model = model.eval() if model is not None else None
        self._sessions: dict[tuple[int, int], Any] = {}
        self._tmp: tempfile.TemporaryDirectory | None = None
        self.k = k
        self.fixed_size: tuple[int, int] | None = None
        if path is not None:
            path = Path(path)
            if not path.is_file():
                raise So3poseError(f"ONNX model not found: {path}")
            meta = read_metadata(path)
            if "image_size" not in meta or "k" not in meta:
                raise So3poseError(f"{path}: not an so3pose export (no so3pose metadata)")
            self.fixed_size = (int(meta["image_size"][0]), int(meta["image_size"][1]))
            self.k = self.k or int(meta["k"])
            self._sessions[self.fixed_size] = _session(path, threads)
        elif self.k is None:
            self.k = int(model_cfg(model).graph_k)

    def session(self, size: tuple[int, int]):
        """The inference session for RGB inputs of ``size`` (exporting it if needed)."""
        if size in self._sessions:
            return self._sessions[size]
        if self.model is None:
            assert self.fixed_size is not None
            raise So3poseError(
                f"the ONNX model was exported for {self.fixed_size[0]}x{self.fixed_size[1]} "
                f"network images (H x W), got {size[0]}x{size[1]}: re-export with "
                f"`so3pose export --image-size {size[0]}x{size[1]}`"
            )
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="so3pose_onnx_")
        path = Path(self._tmp.name) / f"net_{size[0]}x{size[1]}.onnx"
        export_onnx(self.model, path, n_points=256, image_size=size)
        self._sessions[size] = _session(path, self.threads)
        return self._sessions[size]

    def __call__(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """Network outputs of a Batch dict (``rgb``, ``points``, ``normals``, ``pix_idx``).

        Returns:
            dict with ``seg_logits (B, n_cls+1, N)``, ``kp_ofst (B, K, N, 3)``,
            ``ctr_ofst (B, 1, N, 3)`` float32 CPU tensors.
        """
        for key in INPUT_NAMES[:4]:
            if key not in batch:
                raise So3poseError(f"batch is missing {key!r}")
        rgb = batch["rgb"].detach().float().cpu()
        points = batch["points"].detach().float().cpu()
        if points.dim() != 3 or points.shape[2] != 3 or rgb.dim() != 4:
            raise So3poseError(
                f"bad batch shapes: rgb {tuple(rgb.shape)}, points {tuple(points.shape)}"
            )
        size = (int(rgb.shape[2]), int(rgb.shape[3]))
        sess = self.session(size)
        centred = points - points.mean(dim=1, keepdim=True)
        assert self.k is not None
        knn = knn_indices(centred, min(self.k, points.shape[1]))
        feeds = {
            "rgb": rgb.numpy(),
            "points": points.numpy(),
            "normals": batch["normals"].detach().float().cpu().numpy(),
            "pix_idx": batch["pix_idx"].detach().long().cpu().numpy(),
            "knn_idx": knn.numpy(),
        }
        outs = sess.run(list(OUTPUT_NAMES), feeds)
        return {n: torch.from_numpy(np.asarray(o)) for n, o in zip(OUTPUT_NAMES, outs, strict=True)}


class OnnxCropNetwork(_OnCpu):
    """A stage-2 crop network in ONNX Runtime (CPU), called like the torch one.

    Args:
        path: a crop-network export (:func:`so3pose.export.export_crop_onnx`), or None to
            export ``net`` on first use.
        net: the torch crop network (needed when ``path`` is None).
        threads: intra-op threads of ONNX Runtime (default: ``torch.get_num_threads()``).
    """

    def __init__(
        self, path: str | Path | None = None, net: nn.Module | None = None, threads=None
    ) -> None:
        if path is None and net is None:
            raise So3poseError("OnnxCropNetwork needs an ONNX file or a crop network to export")
        self.net, self.threads, self._session = net, threads, None
        self._tmp: tempfile.TemporaryDirectory | None = None
        if path is not None:
            path = Path(path)
            if not path.is_file():
                raise So3poseError(f"ONNX model not found: {path}")
            meta = read_metadata(path)
            if meta.get("kind") != CROP_KIND:
                raise So3poseError(f"{path}: not an so3pose crop-network export")
            self.k, self.n_classes = int(meta["k"]), int(meta["n_classes"])
            self._session = _session(path, threads)
        else:
            assert net is not None
            self.k = int(cast(Any, net).enc.graph_k)
            self.n_classes = int(cast(Any, net).n_classes)

    def session(self):
        """The inference session (exporting the torch network on first use)."""
        if self._session is None:
            assert self.net is not None
            self._tmp = tempfile.TemporaryDirectory(prefix="so3pose_onnx_")
            path = Path(self._tmp.name) / "crop_net.onnx"
            self._session = _session(export_crop_onnx(self.net, path), self.threads)
        return self._session

    def __call__(self, points: Tensor, normals: Tensor, rgb: Tensor, cls: Tensor) -> Tensor:
        """``(B, N, 3)`` centred points, normals, colours, ``(B,)`` classes -> ``(B, K + 1, N,
        3)`` float32 offsets (CPU), as the torch network; the kNN graph is computed here."""
        points = points.detach().float().cpu()
        if points.dim() != 3 or points.shape[2] != 3 or cls.shape != points.shape[:1]:
            raise So3poseError(f"bad crop shapes: points {tuple(points.shape)}, "
                               f"cls {tuple(cls.shape)}")  # fmt: skip
        knn = knn_indices(points, min(self.k, points.shape[1]))
        values = (points, normals.detach().float(), rgb.detach().float(), cls.long(), knn)
        feeds = {n: v.cpu().numpy() for n, v in zip(CROP_INPUT_NAMES, values, strict=True)}
        return torch.from_numpy(np.asarray(self.session().run(None, feeds)[0]))


def _onnx_crop_stage(stage: Any, onnx_path: Path | None, threads) -> None:
    """Swap the torch network of each part of a crop stage for :class:`OnnxCropNetwork` (see
    the module docs)."""
    source = getattr(stage, "source", None)
    for part in stage.parts:
        crop_path = None if onnx_path is None else stage2_onnx_path(onnx_path, part.name)
        if crop_path is not None and crop_path.is_file():
            meta = read_metadata(crop_path)
            if source is not None and meta.get("stage2_sha256") != file_sha256(source):
                raise So3poseError(f"{crop_path} was not exported from {source}: re-export it "
                                   "with `so3pose export`")  # fmt: skip
            part.net = OnnxCropNetwork(crop_path, threads=threads)
        else:
            part.net = OnnxCropNetwork(net=part.net, threads=threads)


def onnx_estimator(
    run: str | Path, onnx_path: str | Path | None = None, threads=None, stage2: bool = True
):
    """An :class:`so3pose.Estimator` of a run whose network runs in ONNX Runtime.

    Args:
        run: run folder or checkpoint (keypoints, model points, sampling settings, weights).
        onnx_path: an exported file (``so3pose export``); None: export the run's network on
            first use for each image size.
        threads: ONNX Runtime intra-op threads.
        stage2: attach the run's stage 2, its crop network in ONNX Runtime as well.
    """
    from so3pose.estimator import Estimator

    est = Estimator.from_checkpoint(run, device="cpu", stage2=stage2)
    if onnx_path is not None:
        meta = read_metadata(onnx_path)
        ids = meta.get("obj_ids")
        if ids is not None and [int(i) for i in ids] != est.obj_ids:
            raise So3poseError(
                f"{onnx_path} was exported for objects {ids}, the run has {est.obj_ids}"
            )
        est.model = OnnxNetwork(onnx_path, threads=threads)  # type: ignore[assignment]
    else:
        est.model = OnnxNetwork(model=est.model, threads=threads)  # type: ignore[assignment]
    if est.stage2 is not None:
        _onnx_crop_stage(est.stage2, None if onnx_path is None else Path(onnx_path), threads)
    return est


BACKENDS = ("torch", "onnx")


def load_estimator(
    run: str | Path,
    device: str = "auto",
    backend: str = "torch",
    onnx_path: str | Path | None = None,
    threads: int | None = None,
    n_points: int | None = None,
    drop_plane: bool | None = None,
    stage2: bool = True,
    max_depth: float | None = None,
    stage2_draws: int | None = None,
    compile: bool = False,
):
    """The :class:`so3pose.Estimator` of ``predict`` / ``evaluate`` for ``--backend``.

    Args:
        run: run folder or checkpoint file.
        device: torch device of the ``torch`` backend (``onnx`` runs on the CPU).
        backend: ``"torch"`` (eager PyTorch) or ``"onnx"`` (ONNX Runtime, CPU).
        onnx_path: exported file for ``onnx`` (None: export on first use per image size).
        threads: ONNX Runtime intra-op threads (default: torch's).
        n_points: points sampled per frame (``--points``; default: the training run's).
        drop_plane: sample off the dominant plane (``--drop-plane``; default: as the run).
        stage2: attach the run's stage-2 crop network when it has one (``--no-stage2``: no).
        max_depth: depth beyond this (metres) counts as missing (``--max-depth``; None: all).
        stage2_draws: crop draws per object of stage 2 (``--stage2-draws``; None: the stage's
            default, :data:`so3pose.stage2.DEFAULT_DRAWS`).
        compile: run the VN edge convolutions as compiled kernels (``--compile``,
            :meth:`so3pose.Estimator.compile`; torch backend only).

    Raises:
        So3poseError: unknown backend, ``onnx`` with a CUDA device, bad files, ``n_points < 1``,
            ``stage2_draws < 1``.
    """
    from so3pose.estimator import Estimator

    if backend not in BACKENDS:
        raise So3poseError(f"--backend {backend!r}: choose one of {list(BACKENDS)}")
    if n_points is not None and n_points < 1:
        raise So3poseError(f"--points must be >= 1, got {n_points}")
    if stage2_draws is not None and stage2_draws < 1:
        raise So3poseError(f"--stage2-draws must be >= 1, got {stage2_draws}")
    if compile and backend != "torch":
        raise So3poseError("--compile compiles the torch network: not with --backend onnx")
    if backend == "torch":
        if onnx_path is not None:
            raise So3poseError("--onnx is only used with --backend onnx")
        est = Estimator.from_checkpoint(run, device=device, stage2=stage2)
    else:
        if device == "cuda":
            raise So3poseError("--backend onnx runs on the CPU: use --device cpu or auto")
        est = onnx_estimator(run, onnx_path, threads=threads, stage2=stage2)
    if n_points is not None:
        est.n_points = int(n_points)
    if drop_plane is not None:
        est.drop_plane = bool(drop_plane)
    from so3pose.data.dataset import check_max_depth

    est.max_depth = check_max_depth(max_depth)
    if stage2_draws is not None and est.stage2 is not None:
        est.stage2.draws = int(stage2_draws)
    if compile:
        est.compile()
    return est
