"""Model zoo: the SO(3)-Pose network and its named variants.

Names (DESIGN §6):

- ``small`` / ``E+F+S`` (default): ResNet-18 truncated after layer2 (output stride 8, as PSPNet's
  dilated trunk) + pyramid pooling, Cr = 64, VN encoder (24, 48, 48) + global, E2I, fusion heads,
  SO3 loss; meant for CPU training and inference with 1024 points and 240x320 images.
- ``E``: no E2I; both heads read ``[F_rgb, F_equi flattened]``; no SO3 loss.
- ``E+F``: E2I + the two fusion modules; no SO3 loss.
- ``baseline``: like ``E+F`` with the non-equivariant point encoder of similar size.
- ``paper``: the full configuration, ResNet-34 (all stages, layers 3-4 dilated), Cr = 128,
  12800 points, 480x640 images, E2I, fusion, SO3 loss.

The ablation variants are ``small``-sized unless overridden.
"""

import dataclasses
from typing import Any

from so3pose.errors import So3poseError
from so3pose.models.pose_net import PoseNet, PoseNetConfig, config_from_dict

__all__ = [
    "MODEL_NAMES",
    "PoseNet",
    "PoseNetConfig",
    "build_model",
    "build_model_from_config",
    "model_config",
]

_PAPER: dict[str, Any] = dict(
    rgb_arch="resnet34",
    rgb_stages=4,
    rgb_channels=128,
    rgb_psp_channels=512,
    rgb_up_channels=(256, 128, 64),
    vn_channels=(32, 64, 64),
    k=16,
    inv_channels=128,
    head_hidden=256,
    n_points=12800,
    image_size=(480, 640),
)

_VARIANTS: dict[str, dict[str, Any]] = {
    "small": {},
    "E+F+S": {},
    "E": dict(fusion=False, so3_weight=0.0),
    "E+F": dict(so3_weight=0.0),
    "baseline": dict(point_encoder="baseline", so3_weight=0.0),
    "paper": _PAPER,
}

MODEL_NAMES: tuple[str, ...] = tuple(_VARIANTS)


def model_config(name: str = "E+F+S", **overrides: Any) -> PoseNetConfig:
    """The resolved :class:`PoseNetConfig` of a named variant with overrides applied.

    Raises:
        So3poseError: unknown name or override key, or inconsistent settings.
    """
    if name not in _VARIANTS:
        raise So3poseError(f"unknown model {name!r}; choose one of {list(MODEL_NAMES)}")
    values = dataclasses.asdict(PoseNetConfig())
    values.update(_VARIANTS[name])
    values["name"] = name
    unknown = sorted(set(overrides) - set(values))
    if unknown:
        raise So3poseError(f"unknown model option(s) {unknown}; known: {sorted(values)}")
    values.update(overrides)
    return config_from_dict(values)


def build_model(name: str = "E+F+S", **overrides: Any) -> PoseNet:
    """Build a named variant, e.g. ``build_model("small", n_objects=3)``."""
    return PoseNet(model_config(name, **overrides))


def build_model_from_config(cfg: dict[str, Any] | PoseNetConfig) -> PoseNet:
    """Rebuild a model from a config dict (``dataclasses.asdict`` of its config, JSON-loaded)."""
    if isinstance(cfg, PoseNetConfig):
        return PoseNet(config_from_dict(dataclasses.asdict(cfg)))
    if not isinstance(cfg, dict):
        raise So3poseError(f"model config must be a dict, got {type(cfg).__name__}")
    return PoseNet(config_from_dict(cfg))
