"""``so3pose predict``: poses for one RGB-D frame, from a run folder alone.

Input conventions:
    RGB: any 8-bit image file OpenCV reads (PNG, JPEG); converted to RGB order.
    depth: a 16-bit (or 8-bit) PNG/TIFF of raw units, or a ``.npy`` array (H, W).
        Metres = raw * depth_scale / 1000, i.e. ``depth_scale`` is millimetres per raw unit as in
        BOP's ``scene_camera.json``: 1.0 for depth in mm, 0.1 for YCB-Video (PoseCNN "factor
        10000": raw / 10000 m), 1000 for a float ``.npy`` already in metres. 0 = missing.
    K: ``fx,fy,cx,cy`` in pixels, pixel (u, v) covering [u, u+1) x [v, v+1) (DESIGN §2).
"""

import math
from pathlib import Path
from typing import Any

import numpy as np

from so3pose.config import PredictConfig
from so3pose.engine.logging_utils import write_json_atomic
from so3pose.errors import So3poseError


def parse_K(text: str) -> np.ndarray:
    """Parse ``fx,fy,cx,cy`` into a (3, 3) float64 intrinsic matrix.

    Raises:
        So3poseError: not four finite numbers, or non-positive focal lengths.
    """
    parts = [p.strip() for p in str(text).replace(" ", ",").split(",") if p.strip()]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise So3poseError(f"--K {text!r}: expected four numbers fx,fy,cx,cy (pixels)")
    fx, fy, cx, cy = values
    if fx <= 0 or fy <= 0:
        raise So3poseError(f"--K {text!r}: focal lengths fx, fy must be positive")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an 8-bit colour image as (H, W, 3) uint8 RGB."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise So3poseError(f"--rgb: file not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise So3poseError(f"--rgb: cannot read image {path}")
    if img.dtype != np.uint8:
        raise So3poseError(f"--rgb {path}: expected an 8-bit image, got {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise So3poseError(f"--rgb {path}: unsupported channel count {img.shape[2]}")
    return np.ascontiguousarray(img)


def read_depth(path: str | Path, depth_scale: float = 1.0) -> np.ndarray:
    """Read a depth image and convert it to (H, W) float32 metres (0 = missing)."""
    import cv2

    path = Path(path)
    if not depth_scale > 0 or not math.isfinite(depth_scale):
        raise So3poseError(f"--depth-scale {depth_scale}: must be a positive number")
    if not path.is_file():
        raise So3poseError(f"--depth: file not found: {path}")
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise So3poseError(f"--depth: cannot read {path} ({e})") from None
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise So3poseError(f"--depth: cannot read image {path}")
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[:, :, 0]
    if raw.ndim != 2:
        raise So3poseError(
            f"--depth {path}: expected a single-channel image, got shape {raw.shape}"
        )
    if not np.issubdtype(raw.dtype, np.number):
        raise So3poseError(f"--depth {path}: not a numeric image")
    depth = raw.astype(np.float64) * (depth_scale / 1000.0)
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth.astype(np.float32)


def pose_dicts(poses) -> list[dict[str, Any]]:
    """``(obj_id, R, t, score)`` poses as JSON objects (m, camera frame, x_cam = R x_obj + t)."""
    return [
        {
            "obj_id": int(obj_id),
            "R": np.asarray(R, dtype=float).tolist(),
            "t": np.asarray(t, dtype=float).reshape(3).tolist(),
            "score": float(score),
        }
        for obj_id, R, t, score in poses
    ]


def poses_to_json(poses, K: np.ndarray, cfg: PredictConfig) -> dict[str, Any]:
    """JSON document of ``predict``: poses in metres, camera frame, x_cam = R x_obj + t."""
    return {
        "units": "m",
        "convention": "x_cam = R @ x_obj + t",
        "rgb": str(cfg.rgb),
        "depth": str(cfg.depth),
        "depth_scale_mm_per_unit": cfg.depth_scale,
        "K": np.asarray(K).tolist(),
        "run": str(cfg.run),
        "icp": cfg.icp,
        "search": cfg.search,
        "poses": pose_dicts(poses),
    }


def predict(cfg: PredictConfig) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
    """Run ``so3pose predict``: read the frame, estimate, write JSON (+ overlay)."""
    K = parse_K(",".join(str(v) for v in cfg.K)) if not isinstance(cfg.K, np.ndarray) else cfg.K
    rgb = read_rgb(cfg.rgb)
    depth = read_depth(cfg.depth, cfg.depth_scale)

    from so3pose.estimator import check_frame
    from so3pose.runtime_onnx import load_estimator

    check_frame(rgb, depth, K, names=(f"--rgb {cfg.rgb}", f"--depth {cfg.depth}"))

    estimator = load_estimator(cfg.run, cfg.device, cfg.backend, cfg.onnx, n_points=cfg.points,
                               drop_plane=cfg.drop_plane, stage2=cfg.stage2,
                               max_depth=cfg.max_depth, stage2_draws=cfg.stage2_draws,
                               compile=cfg.compile)  # fmt: skip
    poses = estimator.predict(rgb, depth, K, icp=cfg.icp, search=cfg.search)
    write_json_atomic(cfg.out, poses_to_json(poses, K, cfg))
    if cfg.overlay:
        from so3pose.viz import draw_overlay, save_image

        image = draw_overlay(rgb, K, poses, estimator.model_points)
        save_image(cfg.overlay, image)
    return poses
