"""Pictures: pose overlays (model points + object axes) and accuracy-vs-threshold plots.

Heavy imports (OpenCV, matplotlib) happen inside the functions.
"""

import colorsys
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

Pose = tuple[int, np.ndarray, np.ndarray, float]
"""``(obj_id, R (3, 3), t (3,) metres, score)`` with x_cam = R x_obj + t."""


def object_color(obj_id: int) -> tuple[int, int, int]:
    """A stable, saturated RGB colour per object id (golden-ratio hue steps)."""
    hue = (0.13 + 0.618034 * int(obj_id)) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.85, 1.0)
    return int(255 * r), int(255 * g), int(255 * b)


def draw_overlay(
    rgb: np.ndarray,
    K: np.ndarray,
    poses: Sequence[tuple[int, np.ndarray, np.ndarray, float]],
    model_points: Mapping[int, np.ndarray],
    max_points: int = 1500,
    dim: float = 0.6,
    show_scores: bool = True,
    label_scale: float = 0.4,
) -> np.ndarray:
    """Draw each object's model points at its estimated pose, with its axes.

    Args:
        rgb: (H, W, 3) uint8 image.
        K: (3, 3) intrinsics, pixel (u, v) covers [u, u+1) x [v, v+1).
        poses: ``(obj_id, R (3,3), t (3,) metres, score)``; x_cam = R x_obj + t.
        model_points: obj_id -> (P, 3) points, object frame, metres.
        max_points: points drawn per object (evenly subsampled).
        dim: brightness factor of the background image.
        show_scores: label each object ``id:score`` (else ``id``), at its origin.
        label_scale: OpenCV font scale of the labels.

    Returns:
        (H, W, 3) uint8 image: points coloured per object; axes x red, y green, z blue, of
        half the object's largest extent, from the model origin.
    """
    import cv2

    from so3pose.geometry.camera import project_points

    out = (np.asarray(rgb, dtype=np.float32) * dim).astype(np.uint8)
    out = np.ascontiguousarray(out)
    H, W = out.shape[:2]
    K = np.asarray(K, dtype=np.float64)
    for obj_id, R, t, score in poses:
        pts = model_points.get(int(obj_id))
        if pts is None or len(pts) == 0:
            continue
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64).reshape(3)
        step = max(1, len(pts) // max_points)
        cam = np.asarray(pts, dtype=np.float64)[::step] @ R.T + t
        cam = cam[cam[:, 2] > 1e-6]
        if len(cam) == 0:
            continue
        uv = np.floor(np.asarray(project_points(cam, K))).astype(np.int64)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        radius = max(0, round(min(H, W) / 320))  # 1-pixel dots on small images
        colour = object_color(obj_id)
        if radius == 0:
            out[uv[ok, 1], uv[ok, 0]] = colour
        else:
            for u, v in uv[ok]:
                cv2.circle(out, (int(u), int(v)), radius, colour, -1)
        extent = float(np.max(np.ptp(np.asarray(pts), axis=0)))
        axes_obj = np.vstack([np.zeros(3), 0.5 * extent * np.eye(3)])
        axes_cam = axes_obj @ R.T + t
        if np.any(axes_cam[:, 2] <= 1e-6):
            continue
        a = np.asarray(project_points(axes_cam, K))
        o = (int(round(a[0, 0])), int(round(a[0, 1])))
        for i, col in enumerate(((255, 0, 0), (0, 255, 0), (0, 0, 255))):
            end = (int(round(a[i + 1, 0])), int(round(a[i + 1, 1])))
            cv2.line(out, o, end, col, 2, cv2.LINE_AA)
        label = f"{int(obj_id)}:{float(score):.2f}" if show_scores else f"{int(obj_id)}"
        cv2.putText(out, label, (o[0] + 3, o[1] - 3), cv2.FONT_HERSHEY_SIMPLEX, label_scale,
                    object_color(obj_id), 1, cv2.LINE_AA)  # fmt: skip
    return out


def display_scale(shape: Sequence[int], min_size: tuple[int, int] = (480, 640)) -> int:
    """The integer factor that enlarges an (H, W) image to at least ``min_size`` (H, W)."""
    H, W = int(shape[0]), int(shape[1])
    return max(1, math.ceil(min_size[0] / H), math.ceil(min_size[1] / W))


def enlarge(rgb: np.ndarray, K: np.ndarray, scale: int) -> tuple[np.ndarray, np.ndarray]:
    """The image ``scale`` times larger (bilinear) and its intrinsics.

    With pixel (u, v) covering [u, u+1) x [v, v+1), image coordinates scale exactly by
    ``scale``: fx, fy, cx, cy (the first two rows of K) are multiplied by it.
    """
    import cv2

    K = np.asarray(K, dtype=np.float64).copy()
    if scale == 1:
        return np.ascontiguousarray(rgb), K
    H, W = rgb.shape[:2]
    big = cv2.resize(np.asarray(rgb), (W * scale, H * scale), interpolation=cv2.INTER_LINEAR)
    K[:2] *= scale
    return big, K


def _text(img, text, org, scale, colour=(255, 255, 255), thickness=1) -> int:
    """Draw text with its baseline at ``org``; returns its width in pixels."""
    import cv2

    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)
    return cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)[0][0]


def legend(
    width: int,
    obj_ids: Iterable[int],
    names: Mapping[int, str] | None = None,
    notes: Mapping[int, str] | None = None,
    scale: float = 0.6,
) -> np.ndarray:
    """A dark band (rows of ``width`` pixels) naming each object next to its colour.

    ``notes``: obj_id -> text after the name (e.g. the estimate's score, "not found"). The band
    ends with the colours of the object axes.
    """
    import cv2

    names, notes = names or {}, notes or {}
    ids = [int(i) for i in obj_ids]
    entries = [" ".join(x for x in (f"{i:02d}", names.get(i, ""), notes.get(i, "")) if x)
               for i in ids]  # fmt: skip
    row_h, pad, box = int(34 * scale / 0.6), 10, int(16 * scale / 0.6)
    sizes = [
        cv2.getTextSize(e, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] + box + 28 for e in entries
    ]
    axes = "axes: x red, y green, z blue"
    sizes.append(cv2.getTextSize(axes, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] + 10)
    rows, x = 1, pad
    for w in sizes:  # how many rows the entries need
        if x + w > width - pad and x > pad:
            rows, x = rows + 1, pad
        x += w
    band = np.full((rows * row_h + pad, width, 3), 32, np.uint8)
    x, y = pad, pad + row_h // 2
    for k, w in enumerate(sizes):
        if x + w > width - pad and x > pad:
            x, y = pad, y + row_h
        if k < len(entries):
            colour = object_color(ids[k])
            cv2.rectangle(band, (x, y - box // 2), (x + box, y + box // 2), colour, -1)
            _text(band, entries[k], (x + box + 8, y + int(6 * scale / 0.6)), scale)
        else:
            _text(band, axes, (x, y + int(6 * scale / 0.6)), scale, (200, 200, 200))
        x += w
    return band


def compare_overlay(
    rgb: np.ndarray,
    K: np.ndarray,
    gt: Sequence[Pose],
    estimates: Sequence[Pose],
    model_points: Mapping[int, np.ndarray],
    names: Mapping[int, str] | None = None,
    titles: tuple[str, str] = ("ground truth", "estimate"),
    min_size: tuple[int, int] = (480, 640),
) -> np.ndarray:
    """Ground truth (left) and estimates (right) of one image, side by side, with a legend.

    Each half is the image enlarged by an integer factor to at least ``min_size`` (H, W)
    (:func:`enlarge`), drawn by :func:`draw_overlay` and titled; below them a :func:`legend`
    names every object of either side, with the estimate's score, "not found" for a
    ground-truth object without an estimate, "no ground truth" for an estimate of an object the
    ground truth does not list.

    Args:
        rgb: (H, W, 3) uint8 image; K: its (3, 3) intrinsics.
        gt, estimates: :data:`Pose` lists (ground-truth scores are not shown).
        model_points: obj_id -> (P, 3) points, object frame, metres.
        names: obj_id -> name for the legend.

    Returns:
        (H', 2 W' + 8 + ..., 3) uint8 image, H' >= min_size[0] plus the legend band.
    """
    big, K2 = enlarge(rgb, K, display_scale(rgb.shape, min_size))
    font = 0.5 if big.shape[0] >= 480 else 0.4
    left = draw_overlay(big, K2, gt, model_points, show_scores=False, label_scale=font)
    right = draw_overlay(big, K2, estimates, model_points, label_scale=font)
    for half, title in ((left, titles[0]), (right, titles[1])):
        _text(half, title, (12, 30), 0.8, (0, 0, 0), 4)
        _text(half, title, (12, 30), 0.8, (255, 255, 255), 2)
    sep = np.full((big.shape[0], 8, 3), 255, np.uint8)
    top = np.concatenate([left, sep, right], axis=1)
    gt_ids = {int(p[0]) for p in gt}
    scores: dict[int, float] = {}
    for p in estimates:
        scores[int(p[0])] = max(float(p[3]), scores.get(int(p[0]), -math.inf))
    notes = {
        i: f"{v:.2f}" + ("" if i in gt_ids else " (no ground truth)") for i, v in scores.items()
    }
    notes |= {i: "(not found)" for i in gt_ids - set(scores)}
    band = legend(top.shape[1], sorted(gt_ids | set(scores)), names, notes)
    return np.concatenate([top, band], axis=0)


def overlays_from_results(
    dataset: str | Path,
    split: str,
    estimates: Iterable,
    model_points: Mapping[int, np.ndarray],
    out_dir: str | Path,
    n_images: int,
    names: Mapping[int, str] | None = None,
    title: str = "estimate",
) -> list[Path]:
    """:func:`compare_overlay` of the first ``n_images`` images of a BOP split (scenes and
    images in increasing order), at the resolution of the split's RGB files.

    Args:
        estimates: ``so3pose.data.bop.PoseEstimate`` rows (e.g. of a results CSV).
        model_points: obj_id -> (P, 3) points (metres); ground truth of other objects is left
            out, as in the evaluation.
        out_dir: written as ``<scene_id>_<im_id>.png`` (6 digits each), atomically.

    Returns:
        The written files.
    """
    from so3pose.data import bop
    from so3pose.data.bop_images import read_rgb

    by_image: dict[tuple[int, int], list[Pose]] = {}
    for e in estimates:
        by_image.setdefault((int(e.scene_id), int(e.im_id)), []).append(
            (int(e.obj_id), e.R, e.t, float(e.score))
        )
    written: list[Path] = []
    for sid in bop.scene_ids(dataset, split):
        sdir = bop.scene_dir(dataset, split, sid)
        gts = bop.load_scene_gt(sdir / "scene_gt.json")
        cams = bop.load_scene_camera(sdir / "scene_camera.json")
        for iid in sorted(gts):
            if len(written) >= n_images:
                return written
            files = [sdir / "rgb" / f"{iid:06d}{ext}" for ext in (".png", ".jpg")]
            rgb_path = next((f for f in files if f.is_file()), files[0])
            gt = [(g.obj_id, g.R, g.t, 1.0) for g in gts[iid] if g.obj_id in model_points]
            image = compare_overlay(read_rgb(rgb_path), cams[iid].K, gt,
                                    by_image.get((sid, iid), []), model_points, names,
                                    titles=("ground truth", title))  # fmt: skip
            path = Path(out_dir) / f"{sid:06d}_{iid:06d}.png"
            save_image(path, image)
            written.append(path)
    return written


def save_image(path: str | Path, rgb: np.ndarray) -> None:
    """Write an RGB uint8 image (format from the suffix, e.g. .png) atomically."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ext = path.suffix or ".png"
    ok, buf = cv2.imencode(ext, cv2.cvtColor(np.asarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR))
    if not ok:
        from so3pose.errors import So3poseError

        raise So3poseError(f"cannot encode image for {path} (unknown suffix {ext!r}?)")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    os.replace(tmp, path)


def plot_accuracy_curves(
    errors: Mapping[str, np.ndarray], path: str | Path, max_threshold: float = 0.1, title: str = ""
) -> None:
    """Accuracy-vs-threshold curves (share of instances with error < threshold), as a PNG.

    Args:
        errors: curve name (e.g. "ADD-S", "ADD(-S)") -> per-instance errors in metres
            (``inf`` for a missing estimate: a failure).
        path: output PNG (written atomically).
        max_threshold: right end of the threshold axis, metres (0.1 m as the YCB-V AUC).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    thresholds = np.linspace(0.0, max_threshold, 201)
    fig, ax = plt.subplots(figsize=(5, 4), dpi=100)
    for name, err in errors.items():
        err = np.asarray(err, dtype=np.float64)
        if err.size == 0:
            continue
        acc = (err[None, :] < thresholds[:, None]).mean(axis=1) * 100.0
        area = float(np.sum(0.5 * (acc[1:] + acc[:-1]) * np.diff(thresholds))) / max_threshold
        ax.plot(thresholds * 100.0, acc, label=f"{name} (area {area:.1f})")
    ax.set_xlabel("threshold [cm]")
    ax.set_ylabel("accuracy [%]")
    ax.set_xlim(0, max_threshold * 100.0)
    ax.set_ylim(0, 100)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    if title:
        ax.set_title(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
