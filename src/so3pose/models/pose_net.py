"""The SO(3)-Pose network: RGB encoder + equivariant point encoder + E2I + fusion heads.

Data flow (DESIGN §1, §3)::

    rgb (B,3,H,W) ──RGBEncoder──> (B,Cr,H,W) ──gather pix_idx──> F_rgb (B,Cr,N)
    points (B,N,3) ──centre──> VN encoder (+normals) ──> F_equi (B,Cv,3,N) ──E2I──> F_inv (B,Ci,N)
    seg head:    [F_rgb, F_inv]          -> seg_logits (B, n_cls+1, N)
    offset head: [F_rgb, F_equi flat]    -> kp_ofst (B,K,N,3), ctr_ofst (B,1,N,3)
                 (strict option: sum_c w_c([F_rgb, F_inv]) v_c, exactly equivariant)

Variants (see ``so3pose.models.build_model``): ``fusion=False`` is the paper's ``E`` ablation
(both heads read ``[F_rgb, F_equi flat]``, no E2I); ``point_encoder="baseline"`` swaps in the
non-equivariant encoder; ``so3_weight > 0`` adds the SO3 loss (``E+F+S``).

Convention: ``points`` are in the camera frame (metres) and are centred here by the mean of the
sampled points of each sample; the mean is not added back anywhere since offsets are
translation-free. Rotating the points (and normals) about the camera origin with the image fixed
leaves ``seg_logits`` unchanged (with E2I) and, with the strict head, rotates the offsets.
"""

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

from so3pose.errors import So3poseError
from so3pose.losses import focal_loss, offset_l1_loss, so3_loss
from so3pose.nn.cnn import RGBEncoder
from so3pose.nn.e2i import E2ILayer
from so3pose.nn.heads import EquivariantOffsetHead, OffsetHead, SegHead
from so3pose.nn.instance_context import InstanceContext
from so3pose.nn.knn import knn_indices
from so3pose.nn.vn_encoder import check_dilations, check_global_pool

POINT_ENCODERS = ("vn", "baseline")


@dataclass
class PoseNetConfig:
    """Configuration of :class:`PoseNet`; JSON-serialisable with ``dataclasses.asdict``."""

    name: str = "E+F+S"
    """Variant name this config was built from (informational)."""
    n_objects: int = 5
    """Number of object classes (the number of embedded demo objects by default)."""
    n_keypoints: int = 8
    """K, FPS keypoints per object (the centre is predicted separately)."""
    rgb_arch: str = "resnet18"
    """ResNet trunk of the 2D encoder: resnet18 or resnet34."""
    rgb_stages: int = 2
    """ResNet stages kept (2: truncated after layer2; 4: full, layers 3-4 dilated)."""
    rgb_channels: int = 64
    """Cr, RGB feature channels per pixel."""
    rgb_psp_channels: int = 128
    """Channels after pyramid pooling."""
    rgb_up_channels: tuple[int, ...] = (64, 32, 32)
    """Channels of the three x2 upsampling blocks."""
    rgb_pretrained: bool = False
    """Load ImageNet weights for the trunk (downloads them; never the default)."""
    point_encoder: str = "vn"
    """vn (SO(3)-equivariant) or baseline (non-equivariant, similar size)."""
    vn_channels: tuple[int, ...] = (24, 48, 48)
    """Vector channels of the point-encoder stages."""
    k: int = 16
    """Neighbours (edges) per point of each point-encoder stage."""
    vn_dilations: tuple[int, ...] = ()
    """Per point-encoder stage, the step of the dilated kNN graph (stage s uses every d-th of
    the ``k * d`` nearest points, a larger neighbourhood for the same cost); empty: all 1."""
    vn_global: str = "scene"
    """Global feature of the VN encoder: ``scene`` (mean over all points) or ``region`` (mean
    over every second of the ``graph_k`` nearest points: context of about one object)."""
    instance_context: bool = False
    """Give the offset heads object-level context: VN features pooled over each predicted
    object and each point's position relative to its object's centroid
    (:class:`so3pose.nn.instance_context.InstanceContext`)."""
    context_channels: int = 32
    """Vector channels of the pooled object features (with ``instance_context``)."""
    use_normals: bool = True
    """Feed the normals to the point encoder as an extra vector channel."""
    fusion: bool = True
    """E2I layer and the two fusion modules (False: the paper's E ablation)."""
    inv_channels: int = 64
    """Ci, channels of F_inv."""
    e2i_orthonormalize: bool = False
    """Orthonormalise the learned E2I frame."""
    head_hidden: int = 128
    """Hidden channels of the two-layer heads."""
    strict_kp_head: bool = False
    """Strictly equivariant offset heads (needs fusion for the invariant weights)."""
    seg_weight: float = 1.0
    kp_weight: float = 1.0
    ctr_weight: float = 1.0
    so3_weight: float = 0.5
    """Loss weights (paper: 1, 1, 1, 0.5); so3_weight 0 turns the SO3 loss off."""
    focal_gamma: float = 2.0
    n_points: int = 1024
    """Points per sample the model is meant for (reference for data sampling)."""
    image_size: tuple[int, int] = (240, 320)
    """(H, W) the model is meant for (reference; any size works)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes kept with the config."""

    @property
    def graph_k(self) -> int:
        """Neighbours per point of the kNN graph the model needs (``k * max(vn_dilations)``)."""
        return int(self.k) * max((int(d) for d in self.vn_dilations), default=1)

    def validate(self) -> None:
        """Raise :class:`So3poseError` on inconsistent settings."""
        if self.point_encoder not in POINT_ENCODERS:
            raise So3poseError(
                f"point_encoder must be one of {POINT_ENCODERS}, got {self.point_encoder!r}"
            )
        if self.strict_kp_head and not self.fusion:
            raise So3poseError("strict_kp_head=True needs fusion=True (invariant weights)")
        check_dilations(self.vn_dilations or None, len(self.vn_channels), "vn_dilations")
        check_global_pool(self.vn_global, 1, "vn_global")
        for key in ("n_objects", "n_keypoints", "rgb_channels", "k", "inv_channels", "head_hidden"):
            if int(getattr(self, key)) < 1:
                raise So3poseError(f"{key} must be >= 1, got {getattr(self, key)}")


def config_from_dict(cfg: dict[str, Any]) -> PoseNetConfig:
    """Build a :class:`PoseNetConfig` from a (JSON-loaded) dict; unknown keys are errors."""
    names = {f.name for f in dataclasses.fields(PoseNetConfig)}
    unknown = sorted(set(cfg) - names)
    if unknown:
        raise So3poseError(f"unknown model config keys: {unknown}; known: {sorted(names)}")
    values = dict(cfg)
    for key in ("rgb_up_channels", "vn_channels", "vn_dilations", "image_size"):
        if key in values:
            values[key] = tuple(int(v) for v in values[key])
    out = PoseNetConfig(**values)
    out.validate()
    return out


def _build_point_encoder(cfg: PoseNetConfig) -> nn.Module:
    if cfg.point_encoder == "vn":
        from so3pose.nn.vn_encoder import VNPointEncoder as encoder_cls
    else:
        from so3pose.nn.baseline import PointEncoderBaseline as encoder_cls  # type: ignore[assignment]
    return encoder_cls(
        k=cfg.k,
        channels=tuple(int(c) for c in cfg.vn_channels),
        use_normals=cfg.use_normals,
        dilations=cfg.vn_dilations or None,
        global_pool=cfg.vn_global,
    )


class PoseNet(nn.Module):
    """SO(3)-Pose network (paper Fig. 2) with its ablation variants.

    Args:
        cfg: the configuration; see :class:`PoseNetConfig`.
    """

    def __init__(self, cfg: PoseNetConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.rgb_encoder = RGBEncoder(
            cfg.rgb_arch,
            out_channels=cfg.rgb_channels,
            pretrained=cfg.rgb_pretrained,
            n_stages=cfg.rgb_stages,
            psp_channels=cfg.rgb_psp_channels,
            up_channels=cfg.rgb_up_channels,
        )
        self.point_encoder = _build_point_encoder(cfg)
        cv: int = int(self.point_encoder.out_channels)  # type: ignore[arg-type]
        cr, ci, hid, K = cfg.rgb_channels, cfg.inv_channels, cfg.head_hidden, cfg.n_keypoints
        self.e2i = E2ILayer(cv, ci, orthonormalize=cfg.e2i_orthonormalize) if cfg.fusion else None
        self.seg_head = SegHead(cr + (ci if cfg.fusion else 3 * cv), cfg.n_objects, hid)
        self.context: InstanceContext | None = None
        self.e2i_offsets: E2ILayer | None = None
        if cfg.instance_context:
            self.context = InstanceContext(cv, cfg.context_channels)
            cv += self.context.out_channels
            if cfg.strict_kp_head:  # invariant weights of the extended vectors
                self.e2i_offsets = E2ILayer(cv, ci, orthonormalize=cfg.e2i_orthonormalize)
        self.kp_head: nn.Module
        self.ctr_head: nn.Module
        if cfg.strict_kp_head:
            self.kp_head = EquivariantOffsetHead(cr + ci, cv, K, hid)
            self.ctr_head = EquivariantOffsetHead(cr + ci, cv, 1, hid)
        else:
            self.kp_head = OffsetHead(cr + 3 * cv, K, hid)
            self.ctr_head = OffsetHead(cr + 3 * cv, 1, hid)

    # -- the point path (everything that sees the points) ------------------------------------
    def encode_points(
        self, centred: Tensor, normals: Tensor | None, knn_idx: Tensor | None = None
    ) -> tuple[Tensor, Tensor | None]:
        """Centred points (B,N,3) [+ normals] -> (F_equi (B,Cv,3,N), F_inv (B,Ci,N) or None)."""
        f_equi = self.point_encoder(
            centred, normals if self.cfg.use_normals else None, knn_idx=knn_idx
        )
        f_inv = self.e2i(f_equi) if self.e2i is not None else None
        return f_equi, f_inv

    def segment(self, f_rgb: Tensor, f_equi: Tensor, f_inv: Tensor | None) -> Tensor:
        """Segmentation logits (B, n_cls+1, N) from the fused features."""
        geo = f_inv if f_inv is not None else f_equi.flatten(1, 2)
        return self.seg_head(torch.cat([f_rgb, geo], dim=1))

    def offsets(
        self,
        f_rgb: Tensor,
        f_equi: Tensor,
        f_inv: Tensor | None,
        centred: Tensor | None = None,
        seg_logits: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Keypoint (B,K,N,3) and centre (B,1,N,3) offsets from the fused features.

        With ``instance_context`` the centred points (B,N,3) and the segmentation logits are
        needed too (the context pools over the predicted objects).
        """
        if self.context is not None:
            if centred is None or seg_logits is None:
                raise So3poseError("offsets: instance_context needs centred points and seg_logits")
            f_equi = torch.cat([f_equi, self.context(f_equi, centred, seg_logits)], dim=1)
            if self.e2i_offsets is not None:
                f_inv = self.e2i_offsets(f_equi)
        if self.cfg.strict_kp_head:
            assert f_inv is not None  # validated: strict head implies fusion
            scalars = torch.cat([f_rgb, f_inv], dim=1)
            return self.kp_head(scalars, f_equi), self.ctr_head(scalars, f_equi)
        fused = torch.cat([f_rgb, f_equi.flatten(1, 2)], dim=1)
        return self.kp_head(fused), self.ctr_head(fused)

    def point_path_offsets(
        self, f_rgb: Tensor, centred: Tensor, normals: Tensor | None, knn_idx: Tensor | None
    ) -> Tensor:
        """The equivariant path f of the SO3 loss: points -> offsets (B, K+1, N, 3), RGB fixed."""
        f_equi, f_inv = self.encode_points(centred, normals, knn_idx)
        seg = self.segment(f_rgb, f_equi, f_inv) if self.context is not None else None
        kp, ctr = self.offsets(f_rgb, f_equi, f_inv, centred, seg)
        return torch.cat([kp, ctr], dim=1)

    # -- public API ----------------------------------------------------------------------------
    def forward(self, batch: dict[str, Any]) -> dict[str, Tensor]:
        """Run the network on a batch (the model contract of DESIGN §6).

        Args:
            batch: dict with ``rgb (B,3,H,W)`` float in [0, 1], ``points (B,N,3)`` camera frame
                metres (not centred), ``normals (B,N,3)``, ``pix_idx (B,N)`` int64 flat ``v*W+u``.

        Returns:
            dict with ``seg_logits (B, n_cls+1, N)``, ``kp_ofst (B,K,N,3)`` and
            ``ctr_ofst (B,1,N,3)`` (metres, camera axes, ``p - keypoint``), plus the fixed
            per-point RGB features ``rgb_feat (B,Cr,N)`` and ``knn_idx (B,N,k)`` reused by
            :meth:`compute_losses`.
        """
        rgb, points, normals, pix_idx = _check_batch(batch)
        f_rgb = self.rgb_encoder.features_at(rgb, pix_idx)  # = gather_pixels(encoder(rgb))
        centred = points - points.mean(dim=1, keepdim=True)
        knn_idx = knn_indices(centred, min(self.cfg.graph_k, centred.shape[1]))
        f_equi, f_inv = self.encode_points(centred, normals, knn_idx)
        seg_logits = self.segment(f_rgb, f_equi, f_inv)
        kp, ctr = self.offsets(f_rgb, f_equi, f_inv, centred, seg_logits)
        return {
            "seg_logits": seg_logits,
            "kp_ofst": kp,
            "ctr_ofst": ctr,
            "rgb_feat": f_rgb,
            "knn_idx": knn_idx,
        }

    def compute_losses(
        self, batch: dict[str, Any], outputs: dict[str, Tensor]
    ) -> dict[str, Tensor]:
        """Training losses ``seg, kp, ctr, so3`` and their weighted ``total``.

        Args:
            batch: the batch given to :meth:`forward`, with targets ``labels (B,N)``,
                ``kp_ofst (B,K,N,3)``, ``ctr_ofst (B,1,N,3)``.
            outputs: the dict returned by :meth:`forward` on that batch.

        Returns:
            dict of scalar tensors. ``so3`` re-runs the point path on the points and normals
            rotated by a fresh random rotation per sample (torch's global RNG), with the same
            RGB feature tensor (held fixed in value, not detached) and the same kNN graph (kNN
            is rotation invariant); it is 0 (not computed) when ``so3_weight == 0``. With
            ``strict_kp_head`` it is 0 up to rounding, so ``so3_weight=0`` saves that pass.
        """
        cfg = self.cfg
        labels = _require(batch, "labels")
        kp_t, ctr_t = _require(batch, "kp_ofst"), _require(batch, "ctr_ofst")
        if kp_t.shape != outputs["kp_ofst"].shape or ctr_t.shape != outputs["ctr_ofst"].shape:
            raise So3poseError(
                f"batch targets kp_ofst {tuple(kp_t.shape)} / ctr_ofst {tuple(ctr_t.shape)} do not "
                f"match the model outputs {tuple(outputs['kp_ofst'].shape)} / "
                f"{tuple(outputs['ctr_ofst'].shape)} (n_keypoints={cfg.n_keypoints})"
            )
        losses = {
            "seg": focal_loss(outputs["seg_logits"], labels, gamma=cfg.focal_gamma),
            "kp": offset_l1_loss(outputs["kp_ofst"], kp_t, labels),
            "ctr": offset_l1_loss(outputs["ctr_ofst"], ctr_t, labels),
        }
        if cfg.so3_weight > 0:
            points = batch["points"].to(outputs["kp_ofst"].dtype)
            centred = points - points.mean(dim=1, keepdim=True)
            normals = batch["normals"].to(centred.dtype) if cfg.use_normals else None
            f_rgb, knn_idx = outputs["rgb_feat"], outputs["knn_idx"]

            def path(pts: Tensor, nrm: Tensor | None) -> Tensor:
                return self.point_path_offsets(f_rgb, pts, nrm, knn_idx)

            reference = torch.cat([outputs["kp_ofst"], outputs["ctr_ofst"]], dim=1)
            losses["so3"] = so3_loss(path, centred, normals, reference=reference)
        else:
            losses["so3"] = torch.zeros((), dtype=losses["seg"].dtype, device=labels.device)
        losses["total"] = (
            cfg.seg_weight * losses["seg"]
            + cfg.kp_weight * losses["kp"]
            + cfg.ctr_weight * losses["ctr"]
            + cfg.so3_weight * losses["so3"]
        )
        return losses


def _require(batch: dict[str, Any], key: str) -> Tensor:
    if key not in batch:
        raise So3poseError(f"batch is missing {key!r} (keys: {sorted(batch)})")
    value = batch[key]
    if not isinstance(value, Tensor):
        raise So3poseError(f"batch[{key!r}] must be a torch tensor, got {type(value).__name__}")
    return value


def _check_batch(batch: dict[str, Any]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Check the model inputs of a batch and return ``rgb, points, normals, pix_idx``."""
    rgb, points = _require(batch, "rgb"), _require(batch, "points")
    normals, pix_idx = _require(batch, "normals"), _require(batch, "pix_idx")
    if rgb.dim() != 4 or rgb.shape[1] != 3:
        raise So3poseError(f"batch['rgb'] must be (B, 3, H, W), got {tuple(rgb.shape)}")
    B = rgb.shape[0]
    if points.dim() != 3 or points.shape[0] != B or points.shape[2] != 3:
        raise So3poseError(f"batch['points'] must be (B={B}, N, 3), got {tuple(points.shape)}")
    if normals.shape != points.shape:
        raise So3poseError(
            f"batch['normals'] must match points {tuple(points.shape)}, got {tuple(normals.shape)}"
        )
    if pix_idx.shape != points.shape[:2]:
        raise So3poseError(
            f"batch['pix_idx'] must be (B, N) = {tuple(points.shape[:2])}, "
            f"got {tuple(pix_idx.shape)}"
        )
    if points.shape[1] < 1:
        raise So3poseError("batch['points'] has no points")
    return rgb, points.to(rgb.dtype), normals.to(rgb.dtype), pix_idx
