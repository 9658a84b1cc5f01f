"""``so3pose.Estimator``: a trained model ready to estimate poses in RGB-D frames (DESIGN §6).

    >>> est = Estimator.from_checkpoint("runs/demo")                    # doctest: +SKIP
    >>> for obj_id, R, t, score in est.predict(rgb, depth, K): ...     # doctest: +SKIP

A checkpoint holds everything inference needs (model config and weights, object ids, keypoints,
model points for ICP and overlays), so a run folder or a single ``.pt`` file is enough.
"""

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from so3pose.blas import one_blas_thread
from so3pose.data.sampling import MIN_VALID_POINTS
from so3pose.engine.checkpoint import resolve_checkpoint
from so3pose.errors import So3poseError


def check_frame(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, names=("rgb", "depth")) -> None:
    """Check an RGB-D frame before inference; one-line :class:`So3poseError` on bad input.

    Args:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float metres, 0 = missing.
        K: (3, 3) intrinsics.
    """
    rgb = np.asarray(rgb)
    depth = np.asarray(depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise So3poseError(f"{names[0]}: expected an (H, W, 3) colour image, got {rgb.shape}")
    if depth.ndim != 2:
        raise So3poseError(f"{names[1]}: expected an (H, W) depth image, got {depth.shape}")
    if rgb.shape[:2] != depth.shape:
        raise So3poseError(
            f"{names[0]} is {rgb.shape[1]}x{rgb.shape[0]} but {names[1]} is "
            f"{depth.shape[1]}x{depth.shape[0]} (width x height): sizes must match"
        )
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise So3poseError("K: expected a (3, 3) intrinsic matrix with positive focal lengths")
    valid = int(np.count_nonzero(np.isfinite(depth) & (depth > 0)))
    if valid == 0:
        raise So3poseError(f"{names[1]}: the depth image is all zero (no valid depth)")
    if valid < MIN_VALID_POINTS:
        raise So3poseError(
            f"{names[1]}: only {valid} valid depth pixels (at least {MIN_VALID_POINTS} needed)"
        )


class Estimator:
    """Pose estimation with a trained :class:`so3pose.models.PoseNet`.

    Args:
        model: the network (moved to ``device``, put in eval mode).
        obj_ids: class ``i + 1`` of the model is object ``obj_ids[i]``.
        keypoints: obj_id -> (K + 1, 3) model keypoints, centre last, object frame, metres.
        model_points: obj_id -> (P, 3) model points, object frame, metres (ICP, overlays).
        n_points: points sampled per frame, as in training. Set ``n_points`` higher afterwards
            (``--points``) to sample more: the network then runs on disjoint subsets of about
            the training count (``points_per_pass``), so each pass sees the density it was
            trained on, and the per-point outputs are joined.
        image_scale: scale applied to the RGB image before the network (as in training).
        depth_fill: fill depth holes before sampling (as in training).
        device: torch device.
        seed: seed of the point sampling (predictions are deterministic for a given seed).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        obj_ids: Sequence[int],
        keypoints: Mapping[int, np.ndarray],
        model_points: Mapping[int, np.ndarray],
        n_points: int,
        image_scale: float = 1.0,
        depth_fill: bool = False,
        drop_plane: bool = False,
        device: str | torch.device = "cpu",
        seed: int = 0,
        diameters: Mapping[int, float] | None = None,
        symmetric_ids: Sequence[int] = (),
    ):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.obj_ids = [int(i) for i in obj_ids]
        self.kp_model = {
            c + 1: np.asarray(keypoints[o], np.float64) for c, o in enumerate(self.obj_ids)
        }
        self.cls_to_obj = {c + 1: o for c, o in enumerate(self.obj_ids)}
        self.keypoints = {o: self.kp_model[c + 1] for c, o in enumerate(self.obj_ids)}
        self.keypoints_dict = {o: {"kp": k[:-1], "ctr": k[-1]} for o, k in self.keypoints.items()}
        self.model_points = {int(k): np.asarray(v, np.float64) for k, v in model_points.items()}
        self.n_points = int(n_points)
        self.points_per_pass = int(n_points)
        self.image_scale = float(image_scale)
        self.depth_fill = bool(depth_fill)
        self.drop_plane = bool(drop_plane)
        self.max_depth: float | None = None
        """Depth beyond this (metres) counts as missing in :meth:`frame_batch` (None: all)."""
        self.stage2: Any = None
        """A :class:`so3pose.stage2.CropStage` that re-predicts each object's votes, or None."""
        self.seed = seed
        self.diameters = dict(diameters or {})
        self.symmetric_ids = [int(i) for i in symmetric_ids]

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str = "auto", stage2: bool = True
    ) -> "Estimator":
        """Load from a run folder (``checkpoints/best.pt``, else ``last.pt``) or a ``.pt`` file.

        With ``stage2``, the crop stage beside it is attached when there is one
        (:func:`so3pose.stage2.stage2_file`: ``<run>/stage2.pt`` or ``<name>.stage2.pt``).

        Raises:
            So3poseError: missing, corrupt or foreign checkpoint; weights not fitting the config.
        """
        from so3pose.engine.checkpoint import load_checkpoint, load_model_state
        from so3pose.engine.distributed import resolve_device
        from so3pose.models import build_model_from_config

        file = resolve_checkpoint(path)
        ckpt = load_checkpoint(file)
        for key in ("model_config", "model", "obj_ids", "keypoints", "model_points"):
            if key not in ckpt:
                raise So3poseError(f"checkpoint {file} lacks {key!r}: not a trained so3pose model")
        model = build_model_from_config(ckpt["model_config"])
        load_model_state(model, ckpt, str(file))
        train_cfg = ckpt.get("train_config") or {}
        n_points = train_cfg.get("n_points") or ckpt["model_config"].get("n_points") or 1024
        est = cls(
            model,
            ckpt["obj_ids"],
            {int(k): v.double().numpy() for k, v in ckpt["keypoints"].items()},
            {int(k): v.double().numpy() for k, v in ckpt["model_points"].items()},
            n_points=n_points,
            image_scale=float(train_cfg.get("image_scale", 1.0)),
            depth_fill=bool(train_cfg.get("depth_fill", False)),
            drop_plane=bool(train_cfg.get("drop_plane", False)),
            device=resolve_device(device),
            seed=int(train_cfg.get("seed", 0)),
            diameters={int(k): float(v) for k, v in ckpt.get("diameters", {}).items()},
            symmetric_ids=ckpt.get("symmetric_ids", []),
        )
        if stage2:
            from so3pose.stage2 import load_crop_stage, stage2_file

            extra = stage2_file(path, file)
            if extra is not None:
                est.stage2 = load_crop_stage(extra, est.obj_ids).to(est.device)
        return est

    def compile(self) -> int:
        """Run the VN edge convolutions of both stages as compiled kernels from the next frame on
        (``--compile``; :mod:`so3pose.nn.compiled`: needs a C++ compiler, the first frames pay
        the compilation). Returns the number of layers switched (0 for an ONNX network)."""
        from so3pose.nn.compiled import compile_edge_convs

        parts = [] if self.stage2 is None else self.stage2.parts
        nets = [self.model, *(p.net for p in parts)]
        return sum(compile_edge_convs(n) for n in nets if isinstance(n, torch.nn.Module))

    def frame_batch(
        self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, with_depth: bool = False
    ) -> dict[str, Any]:
        """The network input (Batch dict, B = 1) of one frame, prepared exactly as in training.

        Args:
            rgb: (H, W, 3) uint8; depth: (H, W) metres (0 = missing); K: (3, 3).
            with_depth: add the depth image and its K (``depth``, ``K_depth``) and the pixels
                of the plane the sampling left out (``plane_mask``) for stage 2 and the search.
        """
        from so3pose.data.bop_images import Frame
        from so3pose.data.dataset import (
            beyond_missing,
            check_max_depth,
            collate,
            depth_entries,
            make_sample,
        )

        depth = beyond_missing(np.asarray(depth, np.float32), check_max_depth(self.max_depth))
        if self.depth_fill:
            from so3pose.data.depth_fill import fill_depth

            depth = fill_depth(depth)
        frame = Frame(0, 0, np.asarray(rgb, np.uint8), depth, np.asarray(K, np.float64), [])
        rng = np.random.default_rng(self.seed)
        sample = make_sample(frame, self.obj_ids, self.keypoints_dict, self.n_points, rng,
                             self.image_scale, drop_plane=self.drop_plane,
                             with_plane_mask=with_depth)  # fmt: skip
        if with_depth:
            sample.update(depth_entries(depth, np.asarray(K, np.float64)))
        batch = collate([sample])
        return {k: v.to(self.device) if torch.is_tensor(v) else v for k, v in batch.items()}

    @torch.no_grad()
    def network_outputs(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The network's per-point outputs (float32) on a Batch dict (``PoseNet.forward``).

        With ``N`` points per frame, ``round(N / points_per_pass)`` passes run on consecutive,
        nearly equal slices of the points (a random sample, so disjoint random subsets at the
        training density); ``seg_logits``, ``kp_ofst``, ``ctr_ofst`` and ``rgb_feat`` are joined
        along the point axis (``knn_idx``, local to a pass, is dropped then).
        """
        n = int(batch["points"].shape[1])
        passes = max(1, round(n / max(self.points_per_pass, 1)))
        if passes == 1:
            outputs = {k: v.float() for k, v in self.model(batch).items()}
        else:
            per_point = ("points", "normals", "pix_idx")
            slices = [torch.tensor_split(batch[k], passes, dim=1) for k in per_point]
            outs = [self.model({**batch, **dict(zip(per_point, part, strict=True))})
                    for part in zip(*slices, strict=True)]  # fmt: skip
            joined = ("seg_logits", "kp_ofst", "ctr_ofst", "rgb_feat")  # point axis 2 in each
            outputs = {k: torch.cat([o[k] for o in outs], dim=2).float()
                       for k in joined if k in outs[0]}  # fmt: skip
        if self.stage2 is not None:
            outputs = self.stage2.refine(
                batch, outputs, self.cls_to_obj, self.image_scale, self.kp_model
            )
        return outputs

    @torch.no_grad()
    def poses_for_batch(
        self,
        batch: Mapping[str, Any],
        icp: bool = False,
        oracle: bool = False,
        search: bool = False,
        outputs: Mapping[str, torch.Tensor] | None = None,
    ) -> list[list[tuple[int, np.ndarray, np.ndarray, float]]]:
        """Poses of every sample of a Batch dict (network, or ``oracle``: GT targets).

        ``outputs``: the batch's :meth:`network_outputs` when already computed (not run again).

        ``search``: model-based multi-start ICP after the network (:mod:`so3pose.pose`, step 5;
        uses the batch's ``depth`` and ``K_depth`` when present).
        """
        from so3pose.pose import poses_for_batch

        if not oracle and outputs is None:
            outputs = self.network_outputs(batch)
        return poses_for_batch(  # type: ignore[return-value]
            batch,
            outputs,
            self.kp_model,
            self.cls_to_obj,
            oracle=oracle,
            icp=icp,
            model_points=self.model_points,
            search=search,
        )

    def predict(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        K: np.ndarray,
        icp: bool = False,
        search: bool = False,
    ) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
        """Poses of the known objects in one RGB-D frame.

        Args:
            rgb: (H, W, 3) uint8 colour image.
            depth: (H, W) float depth in metres, 0 = missing.
            K: (3, 3) intrinsics (pixel (u, v) covers [u, u+1) x [v, v+1)).
            icp: refine each pose by ICP against its segmented points.
            search: refine each pose by the model-based multi-start ICP on the depth image
                (``so3pose.geometry.pose_search``; not the network alone: report it as such).

        Returns:
            list of ``(obj_id, R (3, 3), t (3,) metres, score)``, ``x_cam = R @ x_obj + t``,
            at most one per object, in increasing class order.

        Raises:
            So3poseError: mismatched sizes, too little valid depth, bad K.
        """
        check_frame(rgb, depth, K)
        with one_blas_thread():  # numpy's spinning BLAS threads would slow the network
            batch = self.frame_batch(rgb, depth, K, with_depth=search or self.stage2 is not None)
            poses = self.poses_for_batch(batch, icp=icp, search=search)[0]
        return [tuple(p) for p in poses]  # type: ignore[misc]
