"""Synthetic BOP datasets: random table-top scenes of meshes, ray-cast, written in BOP format.

Scene model (metres): a world frame whose z = 0 plane is a textured table. Each object gets a
rotation (``rotations="uniform"``: Haar-uniform on SO(3); ``"upper"``: upright, z up, with a
uniform yaw, so that the camera only sees it from its upper view hemisphere), rests on the
table by its lowest point, and is placed in a cluster so that objects occlude each other. The
camera looks at the cluster from 0.4-1.5 m, from 20-80 deg above the table, with a uniform
roll. With uniform object rotations the object-to-camera rotations are uniform too.

Every image is drawn from its own generator seeded by ``(seed, split, image index)``, so the
same seed gives the same files and an interrupted run resumes where it stopped: an image whose
files all exist (its annotation part ``<scene>/.synth_parts/{im_id:06d}.json`` is written last)
is not rendered again. All files are written atomically; the scene JSON files at the end.

Visible masks are exact: a pixel belongs to ``mask_visib`` of the instance whose surface the
pixel's ray hits first (BOP's calc_gt_info estimates the same from depth with a 15 mm tolerance).
``mask`` holds the unoccluded silhouette; visib_fract, px_count_all and bbox_obj count the
silhouette also outside the image, as BOP.

Test targets of a ``test*`` split (``test_targets_bop19.json`` for ``test``,
``<split>_targets_bop19.json`` for another: :func:`so3pose.data.bop.targets_file`): as BOP
(bop_toolkit ``get_im_targets`` with ``visib_gt_min = 0.1``), the instances with visib_fract
>= 0.1, counted per image and object.
"""

import contextlib
import logging
import os
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh
from tqdm import tqdm

from so3pose.data import augment, bop
from so3pose.data.objects import demo_objects, write_demo_models
from so3pose.data.render import GroundPlane, Renderer
from so3pose.errors import So3poseError
from so3pose.geometry import random_rotmat

LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
LINEMOD_SIZE = (480, 640)
DEPTH_SCALE = 0.1  # depth png units of 0.1 mm
IMAGES_PER_SCENE = 1000
VISIB_TARGET_MIN = 0.1


@dataclass
class SynthConfig:
    """Settings of one synthesized split (stored in ``<split>/.synth_config.json``)."""

    split: str = "train"
    n_images: int = 10
    height: int = 480
    width: int = 640
    objects_per_image: tuple[int, int] = (3, 5)
    seed: int = 0
    rotations: str = "uniform"
    noise: bool = False
    background: str = "plane"
    n_distractors: tuple[int, int] = (0, 3)
    distance: tuple[float, float] = (0.4, 1.5)
    occluders: tuple[int, int] = (0, 0)
    """More clutter objects per image (with distractors), each set on the table between a
    ground-truth object and the camera so that it hides part of it, as in Occlusion-LineMOD."""
    sensor: str = "gaussian"
    """Depth model of ``noise``: ``gaussian`` (independent axial noise, edge dropouts and random
    holes) or ``structured-light`` (projector shadows, edge and grazing-angle losses, correlated
    noise, 1 mm steps: ``so3pose.data.sensor``)."""
    camera: tuple[float, float, float, float] | None = None
    """Intrinsics ``(fx, fy, cx, cy)`` in pixels at the image size; ``None``: the LineMOD camera
    scaled to the image size."""
    appearance: str = "basic"
    """``basic`` (one light, Lambert, procedural background) or ``photo``: a room (table,
    floor, walls with photograph-like textures), 2-3 coloured lights with cast shadows and
    specular highlights, clutter with random textures, camera effects on the RGB
    (``so3pose.data.appearance``)."""
    placement: str = "cluster"
    """``cluster`` (objects set apart in a cluster) or ``desk``: touching one another and some
    stacked, with every distractor model in use (``so3pose.data.clutter``)."""
    elevation: tuple[float, float] = (20.0, 80.0)
    """Range of the camera's elevation above the table, degrees (drawn uniformly): a
    hand-held or tripod camera looking across a desk sees it from 20-45 deg, with the room
    behind."""


SENSORS = ("gaussian", "structured-light")
APPEARANCES = ("basic", "photo")
PLACEMENTS = ("cluster", "desk")
_STAMPED_IF_CHANGED = ("occluders", "sensor", "camera", "appearance", "placement", "elevation")
"""Fields added after the first splits were made: stamped only when not at their default, so
that the splits made before them stay valid."""


def scaled_K(height: int, width: int, K: np.ndarray = LINEMOD_K) -> np.ndarray:
    """LineMOD intrinsics scaled from 640x480 to (height, width) (pixel-corner convention)."""
    S = np.diag([width / LINEMOD_SIZE[1], height / LINEMOD_SIZE[0], 1.0])
    return S @ K


def mesh_from_model(model: bop.ObjectModel, rgb=None) -> trimesh.Trimesh:
    """A trimesh (m) of a BOP model; uniform colour ``rgb`` when the model has none."""
    if len(model.faces) == 0:
        raise So3poseError(f"model of object {model.obj_id} has no faces; cannot render it")
    colors = model.vertex_colors
    if colors is None:
        c = rgb if rgb is not None else (170, 170, 170)
        colors = np.tile(np.asarray(c, np.uint8), (len(model.vertices), 1))
    return trimesh.Trimesh(model.vertices, model.faces, vertex_colors=colors, process=False)


@contextlib.contextmanager
def _quiet_trimesh():
    """Silence trimesh's logged tracebacks (e.g. texture images a PLY names but lacks)."""
    previous = logging.root.manager.disable
    logging.disable(logging.ERROR)
    try:
        yield
    finally:
        logging.disable(previous)


def _models_dir(path: Path) -> Path:
    for d in (path, path / "models"):
        if (d / "models_info.json").is_file():
            return d
    raise So3poseError(f"{path}: no models_info.json (nor models/models_info.json)")


def load_objects(spec: str | Path, obj_ids: list[int] | None = None):
    """Meshes (m), infos of ``"demo"`` or a BOP models folder: ``(meshes, infos | None, dir)``."""
    if str(spec) == "demo":
        meshes = demo_objects()
        infos, mdir = None, None
    else:
        mdir = _models_dir(Path(spec))
        infos = bop.load_models_info(mdir / "models_info.json")
        ids = sorted(infos) if obj_ids is None else obj_ids
        meshes = {}
        for i in ids:
            if i not in infos:
                raise So3poseError(f"{mdir / 'models_info.json'}: object id {i} not in the models")
            rgb = np.random.default_rng(i).integers(40, 230, 3)  # for models without colours
            meshes[i] = mesh_from_model(bop.load_model(mdir, i), rgb)
    if obj_ids is not None:
        missing = [i for i in obj_ids if i not in meshes]
        if missing:
            raise So3poseError(f"object id(s) {missing} not among the objects {sorted(meshes)}")
        meshes = {i: meshes[i] for i in obj_ids}
    return meshes, infos, mdir


def _texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """Procedural colour texture (size, size, 3) uint8: smooth noise, optional checker/stripes."""
    base = rng.uniform(40, 220, 3)
    res = int(rng.integers(2, 12))
    noise = cv2.resize(
        rng.uniform(-1, 1, (res, res, 3)).astype(np.float32),
        (size, size),
        interpolation=cv2.INTER_CUBIC,
    )
    img = base + noise * rng.uniform(10, 60)
    kind = rng.integers(0, 3)
    yy, xx = np.mgrid[0:size, 0:size]
    if kind == 1:
        n = int(rng.integers(2, 9))
        img = img * np.where(((xx * n // size + yy * n // size) % 2)[..., None] == 0, 1.0, 0.6)
    elif kind == 2:
        n = int(rng.integers(3, 16))
        img = img * (0.8 + 0.2 * np.sin(2 * np.pi * n * xx / size))[..., None]
    img += rng.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    img = cv2.resize(_texture(rng, 128), (width, height), interpolation=cv2.INTER_LINEAR)
    for _ in range(int(rng.integers(0, 8))):
        c = tuple(int(x) for x in rng.integers(0, 256, 3))
        p = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        q = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        cv2.rectangle(img, p, q, c, -1)
    return img


def _look_at(cam_pos: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """R_cam_world of a camera at cam_pos looking at target (image y down), then rolled."""
    z = target - cam_pos
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    Rz = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ np.stack([x, y, z])


def _resting_rotation(rng, rotations: str) -> np.ndarray:
    """(3, 3) object-to-world rotation: Haar-uniform (``uniform``) or upright with a uniform
    yaw (``upper``)."""
    if rotations == "uniform":
        return random_rotmat(rng=rng)
    a = rng.uniform(0, 2 * np.pi)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def _footprint(hull: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (2,) and radius of a posed hull's footprint on the table (x, y), metres."""
    p = (hull @ R.T + t)[:, :2]
    centre = (p.max(0) + p.min(0)) / 2
    return centre, float(np.linalg.norm(p - centre, axis=1).max())


def _place(rng, hulls: list[np.ndarray], rotations: str):
    """World poses (R, t) of objects resting on z = 0 in a cluster, little interpenetration."""
    placed: list[tuple[np.ndarray, float]] = []
    poses = []
    spread = 0.04 + 0.03 * len(hulls)
    for hull in hulls:
        R = _resting_rotation(rng, rotations)
        centre, radius = _footprint(hull, R, np.zeros(3))
        for k in range(60):
            xy = rng.uniform(-spread, spread, 2) * (1 + k / 20)
            if all(np.linalg.norm(xy - q) >= 0.75 * (radius + r) for q, r in placed):
                break
        placed.append((xy, radius))
        t = np.array([*(xy - centre), -(hull @ R.T)[:, 2].min() + 5e-4])
        poses.append((R, t))
    return poses


def _place_occluder(rng, hull: np.ndarray, gt_world, gt_hulls, cam_pos: np.ndarray, cfg):
    """World pose (R, t) of one clutter object resting on the table in front of a random GT
    object: from its footprint towards the camera's foot point by 0.4-1.0 x the two footprint
    radii, up to half its radius aside, so that it hides the lower part of it in the image."""
    j = int(rng.integers(len(gt_world)))
    c_j, r_j = _footprint(gt_hulls[j], *gt_world[j])
    R = _resting_rotation(rng, cfg.rotations)
    c, r = _footprint(hull, R, np.zeros(3))
    toward = cam_pos[:2] - c_j
    toward /= max(float(np.linalg.norm(toward)), 1e-9)
    aside = np.array([-toward[1], toward[0]])
    xy = c_j + toward * (r_j + r) * rng.uniform(0.4, 1.0) + aside * r_j * rng.uniform(-0.5, 0.5)
    return R, np.array([*(xy - c), -(hull @ R.T)[:, 2].min() + 5e-4])


def sample_scene(rng: np.random.Generator, renderer: Renderer, gt_ids, distractor_ids, cfg, K):
    """Draw one scene: GT and distractor poses in the camera frame, plane, light, background."""
    n = int(rng.integers(cfg.objects_per_image[0], cfg.objects_per_image[1] + 1))
    ids = [int(i) for i in rng.choice(gt_ids, size=n, replace=False)]
    if distractor_ids:
        nd = int(rng.integers(cfg.n_distractors[0], cfg.n_distractors[1] + 1))
        ids_d = [int(i) for i in rng.choice(distractor_ids, size=nd, replace=True)]
    else:
        ids_d = []
    hulls = [renderer.hull(i) for i in ids + ids_d]
    if cfg.placement == "desk":
        from so3pose.data.clutter import place_desk

        upright = cfg.rotations == "upper"  # upright objects may be stacked
        rotate = lambda g: _resting_rotation(g, cfg.rotations)  # noqa: E731
        world = place_desk(rng, renderer, ids + ids_d, rotate, n, stack_gt=upright)
    else:
        world = _place(rng, hulls, cfg.rotations)
    target = np.mean([t for _, t in world[:n]], axis=0)
    H, W = cfg.height, cfg.width
    for _ in range(30):  # keep the GT object centres inside the image
        dist = rng.uniform(*cfg.distance)
        el, az = rng.uniform(*np.radians(cfg.elevation)), rng.uniform(0, 2 * np.pi)
        pos = target + dist * np.array(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
        )
        R_cw = _look_at(pos, target + rng.uniform(-0.02, 0.02, 3), rng.uniform(-np.pi, np.pi))
        t_cw = -R_cw @ pos
        c = np.array([R_cw @ t + t_cw for _, t in world[:n]])
        uv = c[:, :2] / c[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        if np.all((uv >= 0) & (uv < [W, H])):
            break
    if distractor_ids and cfg.occluders[1] > 0:
        no = int(rng.integers(cfg.occluders[0], cfg.occluders[1] + 1))
        ids_o = [int(i) for i in rng.choice(distractor_ids, size=no, replace=True)]
        for i in ids_o:
            world.append(_place_occluder(rng, renderer.hull(i), world[:n], hulls[:n], pos, cfg))
        ids_d += ids_o
    poses = [(i, R_cw @ R, R_cw @ t + t_cw) for i, (R, t) in zip(ids + ids_d, world, strict=True)]
    if cfg.appearance == "photo":
        from so3pose.data.appearance import draw_photo

        keys = ids + ids_d
        feet = [_footprint(renderer.hull(k), R, t) for k, (R, t) in zip(keys, world, strict=True)]
        radii = [float(np.linalg.norm(renderer.hull(k), axis=1).max()) for k in keys]
        room = cfg.background == "plane"
        photo = draw_photo(rng, R_cw, t_cw, pos, feet, radii, n, H, W, room=room)
        return dict(gt=poses[:n], distractors=poses[n:], light=None, **photo)
    plane = None
    if cfg.background == "plane":
        plane = GroundPlane(
            R_cw,
            t_cw,
            float(rng.uniform(0.5, 1.5)),
            _texture(rng, 128),
            float(rng.uniform(0.15, 0.8)),
        )
    return dict(
        gt=poses[:n],
        distractors=poses[n:],
        plane=plane,
        light=augment.random_light(rng, R_cw),
        background=_background(rng, H, W),
    )


def bop_bbox(mask: np.ndarray) -> list[int]:
    """BOP (x, y, w, h) box of a mask with w = x_max - x_min (bop_toolkit); -1s when empty."""
    vs, us = np.nonzero(mask)
    if not len(us):
        return [-1, -1, -1, -1]
    return [int(us.min()), int(vs.min()), int(us.max() - us.min()), int(vs.max() - vs.min())]


def _write_png(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise So3poseError(f"{path}: cannot encode PNG")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    os.replace(tmp, path)


def render_image(
    renderer: Renderer, scene: dict, K: np.ndarray, noise: bool, rng, sensor: str = "gaussian"
) -> dict:
    """Render a sampled scene: rgb, depth (m), masks and BOP gt_info of the GT instances.

    With ``noise``, the depth is degraded by the ``sensor`` model (``SynthConfig.sensor``) and,
    in the basic look, the RGB jittered and blurred. A scene with a ``look`` (the photo
    appearance) is shaded and developed by ``so3pose.data.appearance``; its depth is the same
    as in the basic look."""
    poses = scene["gt"] + scene["distractors"]
    look = scene.get("look")
    out = renderer.render(
        K,
        poses,
        background=scene["background"],
        plane=scene["plane"],
        light=scene["light"],
        gbuffer=look is not None,
    )
    rgb, depth = out.rgb, out.depth
    if look is not None:
        from so3pose.data.appearance import develop, shade
        from so3pose.data.depth_stats import luminance
        from so3pose.data.sensor import structured_light_depth

        rgb = develop(shade(out, K, renderer, poses, look), look.camera)
        if noise and sensor == "structured-light":
            depth = structured_light_depth(depth, K, rng, luminance=luminance(rgb))
        elif noise:
            depth = augment.add_depth_noise(depth, rng)
    elif noise and sensor == "structured-light":
        from so3pose.data.depth_stats import luminance
        from so3pose.data.sensor import structured_light_depth

        rgb = augment.blur(augment.color_jitter(rgb, rng), rng)
        depth = structured_light_depth(depth, K, rng, luminance=luminance(rgb))
    elif noise:
        rgb, depth = augment.degrade(rgb, depth, rng)
    infos = []
    for i in range(len(scene["gt"])):
        n_all, n_vis = out.px_count_all[i], int(out.visib_masks[i].sum())
        infos.append(
            {
                "bbox_obj": list(out.bbox_obj[i]) if n_vis > 0 else [-1, -1, -1, -1],
                "bbox_visib": bop_bbox(out.visib_masks[i]),
                "px_count_all": int(n_all),
                "px_count_valid": int((depth[out.full_masks[i]] > 0).sum()),
                "px_count_visib": n_vis,
                "visib_fract": float(n_vis / n_all) if n_all > 0 else 0.0,
            }
        )
    n = len(scene["gt"])
    return dict(
        rgb=rgb, depth=depth, visib=out.visib_masks[:n], full=out.full_masks[:n], info=infos
    )


def _image_files(sdir: Path, im_id: int, n_inst: int) -> list[Path]:
    files = [sdir / "rgb" / f"{im_id:06d}.png", sdir / "depth" / f"{im_id:06d}.png"]
    for k in range(n_inst):
        files += [sdir / d / f"{im_id:06d}_{k:06d}.png" for d in ("mask", "mask_visib")]
    return files


def _write_image(sdir: Path, im_id: int, img: dict) -> None:
    _write_png(sdir / "rgb" / f"{im_id:06d}.png", cv2.cvtColor(img["rgb"], cv2.COLOR_RGB2BGR))
    raw = np.round(img["depth"].astype(np.float64) * 1000.0 / DEPTH_SCALE)
    raw[raw > 65535] = 0  # beyond the 16-bit range: missing, like a sensor out of range
    _write_png(sdir / "depth" / f"{im_id:06d}.png", raw.astype(np.uint16))
    for k, (full, vis) in enumerate(zip(img["full"], img["visib"], strict=True)):
        _write_png(sdir / "mask" / f"{im_id:06d}_{k:06d}.png", full.astype(np.uint8) * 255)
        _write_png(sdir / "mask_visib" / f"{im_id:06d}_{k:06d}.png", vis.astype(np.uint8) * 255)


def _prepare_models(out_dir: Path, meshes, infos, mdir, objects) -> None:
    models = out_dir / "models"
    source = {"objects": str(objects), "obj_ids": sorted(meshes)}
    src_path = models / ".synth_source.json"
    if src_path.is_file() and bop.load_json(src_path) != source:
        raise So3poseError(
            f"{models}: holds other objects than {objects} {sorted(meshes)}; use a new --out"
        )
    models.mkdir(parents=True, exist_ok=True)
    bop.write_json(src_path, source)
    if infos is None:
        write_demo_models(models)
        return
    models.mkdir(parents=True, exist_ok=True)
    for i in meshes:
        src, dst = bop.model_path(mdir, i), bop.model_path(models, i)
        if src.resolve() != dst.resolve():
            tmp = dst.with_name(dst.name + ".tmp")
            tmp.write_bytes(src.read_bytes())
            os.replace(tmp, dst)
    bop.write_models_info(models / "models_info.json", {i: infos[i] for i in meshes})


LOCK_NAME = ".synth.lock"
"""File in a split's folder while a ``synthesize`` writes the split (it holds the writer's pid)."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


@contextlib.contextmanager
def split_lock(split_dir: Path):
    """Hold ``split_dir/LOCK_NAME`` while writing the split; one writer per split at a time.

    A lock left by a process that no longer runs (killed) is taken over.

    Raises:
        So3poseError: another live process holds the lock.
    """
    split_dir.mkdir(parents=True, exist_ok=True)
    lock = split_dir / LOCK_NAME
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
                age = time.time() - lock.stat().st_mtime
            except FileNotFoundError:  # its writer just finished: try again
                continue
            except (OSError, ValueError):
                pid, age = 0, 0.0
            # No pid yet: a writer between creating the lock and writing its pid, unless old.
            held = (pid != os.getpid() and _pid_alive(pid)) if pid else age < 10.0
            if held:
                who = f" (pid {pid})" if pid else ""
                raise So3poseError(
                    f"{split_dir}: another so3pose synth{who} is writing this split; "
                    f"wait for it, or use another --split or --out"
                ) from None
            lock.unlink(missing_ok=True)  # stale: its writer is gone
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        break
    else:
        raise So3poseError(f"{split_dir}: could not take the lock {lock}")
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def synthesize(
    objects: str | Path,
    out_dir: str | Path,
    cfg: SynthConfig,
    obj_ids: list[int] | None = None,
    distractors: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """Render ``cfg.n_images`` scenes of ``objects`` ("demo" or a BOP models folder) into a
    complete BOP dataset at ``out_dir`` (models, camera.json, split scenes, targets for test).

    Returns:
        ``out_dir`` as a Path.
    """
    out_dir = Path(out_dir)
    a, b = cfg.objects_per_image
    meshes, infos, mdir = load_objects(objects, obj_ids)
    if not (1 <= a <= b <= len(meshes)):
        raise So3poseError(
            f"--objects-per-image {a}-{b}: need 1 <= A <= B <= {len(meshes)} objects"
        )
    if cfg.height < 8 or cfg.width < 8:
        raise So3poseError(f"--size {cfg.height}x{cfg.width}: image too small (min 8x8)")
    if cfg.rotations not in ("uniform", "upper"):
        raise So3poseError(f"--rotations {cfg.rotations!r}: expected uniform or upper")
    for name, value, allowed in (
        ("--sensor", cfg.sensor, SENSORS),
        ("--appearance", cfg.appearance, APPEARANCES),
        ("--placement", cfg.placement, PLACEMENTS),
    ):
        if value not in allowed:
            raise So3poseError(f"{name} {value!r}: expected one of {', '.join(allowed)}")
    lo, hi = cfg.elevation
    if not 0 < lo <= hi <= 90:
        raise So3poseError(f"--elevation {lo:g}-{hi:g}: need 0 < A <= B <= 90 degrees")
    if cfg.camera is not None and (len(cfg.camera) != 4 or min(cfg.camera[:2]) <= 0):
        raise So3poseError(f"--camera: expected positive fx, fy and cx, cy, got {cfg.camera}")
    all_meshes = dict(meshes)
    d_ids: list[int] = []
    if distractors is not None:
        ddir = _models_dir(Path(distractors))
        d_infos = bop.load_models_info(ddir / "models_info.json")
        n_models = 8 if cfg.placement == "cluster" else len(d_infos)
        pick = np.random.default_rng(cfg.seed).permutation(sorted(d_infos))[:n_models]
        for k, i in enumerate(sorted(int(x) for x in pick)):
            rgb = np.random.default_rng([cfg.seed, i]).integers(30, 230, 3)
            with _quiet_trimesh():  # BOP YCB-V PLYs name texture images that are not there
                model = bop.load_model(ddir, i)
            all_meshes[-(k + 1)] = mesh_from_model(model, rgb)
            d_ids.append(-(k + 1))
    src = "demo" if str(objects) == "demo" else str(Path(objects).resolve())
    stamp = {
        **asdict(cfg),
        "n_images": None,
        "objects": src,
        "obj_ids": sorted(meshes),
        "distractors": None if distractors is None else str(Path(distractors).resolve()),
    }
    for key in _STAMPED_IF_CHANGED:  # added later: splits made before still match
        if getattr(cfg, key) == getattr(SynthConfig, key):
            del stamp[key]
    stamp = {k: list(v) if isinstance(v, tuple) else v for k, v in stamp.items()}
    split_dir = out_dir / cfg.split
    cfg_path = split_dir / ".synth_config.json"
    if cfg_path.is_file() and bop.load_json(cfg_path) != stamp:
        raise So3poseError(f"{split_dir}: holds a split made with other settings; use a new --out")
    _prepare_models(out_dir, meshes, infos, mdir, src)  # checks first, then writes
    with split_lock(split_dir):  # one writer per split from here on
        bop.write_json(cfg_path, stamp)
        K = scaled_K(cfg.height, cfg.width)
        if cfg.camera is not None:
            fx, fy, cx, cy = (float(v) for v in cfg.camera)
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        bop.write_json(
            out_dir / "camera.json",
            {
                "cx": float(K[0, 2]),
                "cy": float(K[1, 2]),
                "depth_scale": DEPTH_SCALE,
                "fx": float(K[0, 0]),
                "fy": float(K[1, 1]),
                "height": cfg.height,
                "width": cfg.width,
            },
        )
        renderer = Renderer(all_meshes, cfg.height, cfg.width)
        split_code = zlib.crc32(cfg.split.encode())
        parts: dict[int, dict[int, dict]] = {}
        for idx in tqdm(range(cfg.n_images), desc=f"synth {cfg.split}", disable=not progress):
            scene_id, im_id = divmod(idx, IMAGES_PER_SCENE)
            sdir = split_dir / f"{scene_id:06d}"
            part_path = sdir / ".synth_parts" / f"{im_id:06d}.json"
            if part_path.is_file():
                part = bop.load_json(part_path)
                if all(p.is_file() for p in _image_files(sdir, im_id, len(part["gt"]))):
                    parts.setdefault(scene_id, {})[im_id] = part
                    continue
            rng = np.random.default_rng([cfg.seed, split_code, idx])
            scene = sample_scene(rng, renderer, sorted(meshes), d_ids, cfg, K)
            img = render_image(renderer, scene, K, cfg.noise, rng, sensor=cfg.sensor)
            for d in ("rgb", "depth", "mask", "mask_visib", ".synth_parts"):
                (sdir / d).mkdir(parents=True, exist_ok=True)
            _write_image(sdir, im_id, img)
            part = {
                "gt": [
                    [i, np.asarray(R).ravel().tolist(), np.asarray(t).tolist()]
                    for i, R, t in scene["gt"]
                ],
                "info": img["info"],
            }
            bop.write_json(part_path, part)
            parts.setdefault(scene_id, {})[im_id] = part
        targets = []
        for scene_id, ims in sorted(parts.items()):
            sdir = split_dir / f"{scene_id:06d}"
            gt = {
                im: [
                    bop.GTInstance(int(i), np.reshape(R, (3, 3)), np.asarray(t))
                    for i, R, t in p["gt"]
                ]
                for im, p in sorted(ims.items())
            }
            bop.write_scene_gt(sdir / "scene_gt.json", gt)
            bop.write_scene_camera(
                sdir / "scene_camera.json",
                {im: bop.CameraInfo(K, DEPTH_SCALE) for im in sorted(ims)},
            )
            bop.write_scene_gt_info(
                sdir / "scene_gt_info.json", {im: p["info"] for im, p in sorted(ims.items())}
            )
            for im, p in sorted(ims.items()):
                counts: dict[int, int] = {}
                for (i, _, _), info in zip(p["gt"], p["info"], strict=True):
                    if info["visib_fract"] >= VISIB_TARGET_MIN:
                        counts[int(i)] = counts.get(int(i), 0) + 1
                targets += [bop.Target(scene_id, im, i, c) for i, c in sorted(counts.items())]
        if cfg.split.startswith("test"):
            bop.write_targets(bop.targets_file(out_dir, cfg.split), targets)
    return out_dir
