"""BOP annotation and results files: readers and atomic writers (no images).

This is the only module that knows BOP millimetres and BOP keys (``cam_R_m2c``, ``cam_t_m2c``,
``obj_id``, ``scene_id``, ``im_id``, ``depth_scale``). Everything it returns is in metres,
float64 numpy, with column vectors ``x_cam = R @ x_obj + t``.

Files (BOP scene-wise format, https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md):
    ``models*/models_info.json``   {obj_id: {diameter, min_x.., size_x.., symmetries_*}} (mm)
    ``models*/obj_{obj_id:06d}.ply``  meshes in mm
    ``<split>/<scene>/scene_gt.json``       {im_id: [{cam_R_m2c (9), cam_t_m2c (3, mm), obj_id}]}
    ``<split>/<scene>/scene_camera.json``   {im_id: {cam_K (9), depth_scale, ...}}
    ``<split>/<scene>/scene_gt_info.json``  {im_id: [{bbox_*, px_count_*, visib_fract}]}
    (``<scene>`` is ``{scene_id:06d}``)
    ``test_targets_bop19.json``    [{scene_id, im_id, obj_id, inst_count}]
    results CSV ``scene_id,im_id,obj_id,score,R,t,time`` (R row-major, t in mm, time in s)

Every missing, unreadable or malformed file raises :class:`So3poseError` naming the file.
All writers are atomic (``path.tmp`` then ``os.replace``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from so3pose.errors import So3poseError

MM = 1000.0  # millimetres per metre
RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
GT_INFO_KEYS = (
    "bbox_obj",
    "bbox_visib",
    "px_count_all",
    "px_count_valid",
    "px_count_visib",
    "visib_fract",
)
PathLike = str | Path


# --------------------------------------------------------------------------------------------
# Data classes (metres)
# --------------------------------------------------------------------------------------------


@dataclass
class ModelInfo:
    """Metadata of one object model (``models_info.json`` entry), in metres.

    Attributes:
        obj_id: BOP object id.
        diameter: largest distance between two model vertices, m.
        min_xyz: (3,) minimum corner of the model's axis-aligned bounding box, m.
        size: (3,) bounding-box extents, m.
        symmetries_discrete: list of (4, 4) transforms (object frame, translation in m).
        symmetries_continuous: list of dicts ``axis`` (3,) unit-free and ``offset`` (3,) m.
    """

    obj_id: int
    diameter: float
    min_xyz: np.ndarray
    size: np.ndarray
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[dict[str, np.ndarray]] = field(default_factory=list)

    @property
    def is_symmetric(self) -> bool:
        """True when the model has any discrete or continuous symmetry."""
        return bool(self.symmetries_discrete or self.symmetries_continuous)


@dataclass
class ObjectModel:
    """A mesh in its object frame, metres.

    Attributes:
        obj_id: BOP object id.
        vertices: (N, 3) float64, m.
        faces: (F, 3) int64 vertex indices (F = 0 for a point cloud).
        vertex_normals: (N, 3) float64 or None when the file has none.
        vertex_colors: (N, 3) uint8 RGB or None when the file has none.
    """

    obj_id: int
    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None


@dataclass
class GTInstance:
    """One ground-truth object instance: ``x_cam = R @ x_obj + t``; R (3, 3), t (3,) in m."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray


@dataclass
class CameraInfo:
    """Per-image camera: K (3, 3) pixels; depth in m = raw png value * depth_scale / 1000."""

    K: np.ndarray
    depth_scale: float


@dataclass
class Target:
    """One BOP 2019 estimation target: find ``inst_count`` instances of ``obj_id`` in the image."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


@dataclass
class PoseEstimate:
    """One row of a BOP results file: R (3, 3), t (3,) in m, time in s (-1 if unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


# --------------------------------------------------------------------------------------------
# Low-level helpers
# --------------------------------------------------------------------------------------------


def _atomic_write_text(path: PathLike, text: str) -> None:
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise So3poseError(f"{path}: cannot write file ({e.strerror or e})") from e


def write_json(path: PathLike, data: Any) -> None:
    """Write ``data`` as JSON atomically (``path.tmp`` then ``os.replace``)."""
    _atomic_write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def load_json(path: PathLike) -> Any:
    """Read a JSON file; a missing, unreadable or malformed file raises So3poseError naming it."""
    path = Path(path)
    if not path.is_file():
        raise So3poseError(f"{path}: file not found")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise So3poseError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from e
    except (OSError, UnicodeDecodeError) as e:
        raise So3poseError(f"{path}: cannot read file ({e})") from e


def _int_key(path: Path, key: str, what: str) -> int:
    try:
        return int(key)
    except (TypeError, ValueError):
        raise So3poseError(f"{path}: {what} key {key!r} is not an integer") from None


def _floats(path: Path, where: str, value: Any, n: int, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise So3poseError(f"{path}: {where}: '{name}' is not a list of numbers") from None
    if arr.size != n or not np.all(np.isfinite(arr)):
        raise So3poseError(f"{path}: {where}: '{name}' must hold {n} finite numbers")
    return arr


def _get(path: Path, where: str, entry: Any, key: str) -> Any:
    if not isinstance(entry, dict):
        raise So3poseError(f"{path}: {where}: expected an object, got {type(entry).__name__}")
    if key not in entry:
        raise So3poseError(f"{path}: {where}: missing key '{key}'")
    return entry[key]


def _dict_of(path: Path, data: Any) -> dict:
    if not isinstance(data, dict):
        raise So3poseError(f"{path}: expected a JSON object at top level")
    return data


def _num(x: float) -> float | int:
    """A JSON-friendly number (ints stay ints)."""
    f = float(x)
    return int(f) if f.is_integer() and abs(f) < 2**53 else f


# --------------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------------


def load_models_info(path: PathLike) -> dict[int, ModelInfo]:
    """Read ``models_info.json`` (mm) into ``{obj_id: ModelInfo}`` (m)."""
    path = Path(path)
    data = _dict_of(path, load_json(path))
    infos: dict[int, ModelInfo] = {}
    for key, entry in data.items():
        obj_id = _int_key(path, key, "object")
        where = f"object {obj_id}"
        diameter = _floats(path, where, _get(path, where, entry, "diameter"), 1, "diameter")[0]
        min_xyz = np.array(
            [float(entry.get(k, 0.0)) for k in ("min_x", "min_y", "min_z")], dtype=np.float64
        )
        size = np.array(
            [float(entry.get(k, 0.0)) for k in ("size_x", "size_y", "size_z")], dtype=np.float64
        )
        disc = []
        for i, sym in enumerate(entry.get("symmetries_discrete", []) or []):
            T = _floats(path, f"{where} symmetries_discrete[{i}]", sym, 16, "matrix")
            T = T.reshape(4, 4).copy()
            T[:3, 3] /= MM
            disc.append(T)
        cont = []
        for i, sym in enumerate(entry.get("symmetries_continuous", []) or []):
            w = f"{where} symmetries_continuous[{i}]"
            axis = _floats(path, w, _get(path, w, sym, "axis"), 3, "axis")
            offset = _floats(path, w, _get(path, w, sym, "offset"), 3, "offset") / MM
            cont.append({"axis": axis, "offset": offset})
        infos[obj_id] = ModelInfo(
            obj_id=obj_id,
            diameter=float(diameter) / MM,
            min_xyz=min_xyz / MM,
            size=size / MM,
            symmetries_discrete=disc,
            symmetries_continuous=cont,
        )
    return infos


def write_models_info(path: PathLike, infos: dict[int, ModelInfo]) -> None:
    """Write ``{obj_id: ModelInfo}`` (m) as a BOP ``models_info.json`` (mm), atomically."""
    out: dict[str, Any] = {}
    for obj_id in sorted(infos):
        info = infos[obj_id]
        entry: dict[str, Any] = {"diameter": float(info.diameter) * MM}
        for k, v in zip(("min_x", "min_y", "min_z"), np.asarray(info.min_xyz) * MM, strict=True):
            entry[k] = float(v)
        for k, v in zip(("size_x", "size_y", "size_z"), np.asarray(info.size) * MM, strict=True):
            entry[k] = float(v)
        if info.symmetries_discrete:
            syms = []
            for T in info.symmetries_discrete:
                T_mm = np.array(T, dtype=np.float64).reshape(4, 4).copy()
                T_mm[:3, 3] *= MM
                syms.append([_num(v) for v in T_mm.reshape(-1)])
            entry["symmetries_discrete"] = syms
        if info.symmetries_continuous:
            entry["symmetries_continuous"] = [
                {
                    "axis": [_num(v) for v in np.asarray(s["axis"], dtype=np.float64)],
                    "offset": [_num(v) for v in np.asarray(s["offset"], dtype=np.float64) * MM],
                }
                for s in info.symmetries_continuous
            ]
        out[str(int(obj_id))] = entry
    write_json(path, out)


def model_path(models_dir: PathLike, obj_id: int) -> Path:
    """Path of the BOP model PLY of ``obj_id``: ``models_dir/obj_{obj_id:06d}.ply``."""
    return Path(models_dir) / f"obj_{int(obj_id):06d}.ply"


def load_model(models_dir: PathLike, obj_id: int) -> ObjectModel:
    """Read a BOP model PLY (mm) as an :class:`ObjectModel` in metres (vertices kept as stored)."""
    import trimesh

    path = model_path(models_dir, obj_id)
    if not path.is_file():
        raise So3poseError(f"{path}: model file not found")
    try:
        # Texture images are not needed (and often absent): skip them, no warnings.
        geom = trimesh.load(str(path), process=False, skip_materials=True)
    except Exception as e:  # trimesh raises many types on bad files
        raise So3poseError(f"{path}: cannot read PLY ({e})") from e
    if isinstance(geom, trimesh.Scene):
        geoms = list(geom.geometry.values())
        if len(geoms) != 1:
            raise So3poseError(f"{path}: expected one mesh, found {len(geoms)}")
        geom = geoms[0]
    vertices = np.asarray(getattr(geom, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[0] == 0 or vertices.shape[1] != 3:
        raise So3poseError(f"{path}: no vertices")
    faces = np.asarray(getattr(geom, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    normals = None
    colors = None
    if isinstance(geom, trimesh.Trimesh):
        # Only normals stored in the file (trimesh would otherwise compute them lazily).
        if "vertex_normals" in geom._cache.cache:
            normals = np.asarray(geom.vertex_normals, dtype=np.float64)
        visual: Any = geom.visual
        if getattr(visual, "kind", None) == "vertex":
            vc = np.asarray(visual.vertex_colors)
            if vc.shape[0] == vertices.shape[0]:
                colors = vc[:, :3].astype(np.uint8)
    else:
        pc_colors = getattr(geom, "colors", None)
        if pc_colors is not None and len(pc_colors) == len(vertices):
            colors = np.asarray(pc_colors)[:, :3].astype(np.uint8)
    return ObjectModel(
        obj_id=int(obj_id),
        vertices=vertices / MM,
        faces=faces,
        vertex_normals=normals,
        vertex_colors=colors,
    )


# --------------------------------------------------------------------------------------------
# Scene annotations
# --------------------------------------------------------------------------------------------


def load_scene_gt(path: PathLike) -> dict[int, list[GTInstance]]:
    """Read ``scene_gt.json`` into ``{im_id: [GTInstance]}`` (t in m), file order kept."""
    path = Path(path)
    data = _dict_of(path, load_json(path))
    out: dict[int, list[GTInstance]] = {}
    for key, entries in data.items():
        im_id = _int_key(path, key, "image")
        if not isinstance(entries, list):
            raise So3poseError(f"{path}: image {im_id}: expected a list of instances")
        insts = []
        for i, e in enumerate(entries):
            where = f"image {im_id} instance {i}"
            R = _floats(path, where, _get(path, where, e, "cam_R_m2c"), 9, "cam_R_m2c")
            t = _floats(path, where, _get(path, where, e, "cam_t_m2c"), 3, "cam_t_m2c")
            obj_id = _get(path, where, e, "obj_id")
            insts.append(GTInstance(obj_id=int(obj_id), R=R.reshape(3, 3), t=t / MM))
        out[im_id] = insts
    return out


def write_scene_gt(path: PathLike, scene_gt: dict[int, list[GTInstance]]) -> None:
    """Write ``{im_id: [GTInstance]}`` (m) as BOP ``scene_gt.json`` (mm), atomically."""
    out = {
        str(int(im_id)): [
            {
                "cam_R_m2c": [float(v) for v in np.asarray(g.R, dtype=np.float64).reshape(-1)],
                "cam_t_m2c": [float(v) for v in np.asarray(g.t, dtype=np.float64) * MM],
                "obj_id": int(g.obj_id),
            }
            for g in scene_gt[im_id]
        ]
        for im_id in sorted(scene_gt)
    }
    write_json(path, out)


def load_scene_camera(path: PathLike) -> dict[int, CameraInfo]:
    """Read ``scene_camera.json`` into ``{im_id: CameraInfo}``."""
    path = Path(path)
    data = _dict_of(path, load_json(path))
    out: dict[int, CameraInfo] = {}
    for key, e in data.items():
        im_id = _int_key(path, key, "image")
        where = f"image {im_id}"
        K = _floats(path, where, _get(path, where, e, "cam_K"), 9, "cam_K").reshape(3, 3)
        depth_scale = float(e.get("depth_scale", 1.0)) if isinstance(e, dict) else 1.0
        out[im_id] = CameraInfo(K=K, depth_scale=depth_scale)
    return out


def write_scene_camera(path: PathLike, scene_camera: dict[int, CameraInfo]) -> None:
    """Write ``{im_id: CameraInfo}`` as BOP ``scene_camera.json``, atomically."""
    out = {
        str(int(im_id)): {
            "cam_K": [float(v) for v in np.asarray(c.K, dtype=np.float64).reshape(-1)],
            "depth_scale": float(c.depth_scale),
        }
        for im_id, c in sorted(scene_camera.items())
    }
    write_json(path, out)


def load_scene_gt_info(path: PathLike) -> dict[int, list[dict]]:
    """Read ``scene_gt_info.json`` into ``{im_id: [dict]}`` with the BOP keys of GT_INFO_KEYS."""
    path = Path(path)
    data = _dict_of(path, load_json(path))
    out: dict[int, list[dict]] = {}
    for key, entries in data.items():
        im_id = _int_key(path, key, "image")
        if not isinstance(entries, list):
            raise So3poseError(f"{path}: image {im_id}: expected a list of instances")
        infos = []
        for i, e in enumerate(entries):
            where = f"image {im_id} instance {i}"
            vf = _get(path, where, e, "visib_fract")
            try:
                vf = float(vf)
            except (TypeError, ValueError):
                raise So3poseError(f"{path}: {where}: 'visib_fract' is not a number") from None
            info = {k: e[k] for k in GT_INFO_KEYS if k in e}
            info["visib_fract"] = vf
            infos.append(info)
        out[im_id] = infos
    return out


def write_scene_gt_info(path: PathLike, scene_gt_info: dict[int, list[dict]]) -> None:
    """Write ``{im_id: [dict]}`` as BOP ``scene_gt_info.json``, atomically."""

    def clean(v: Any) -> Any:
        if isinstance(v, np.ndarray | list | tuple):
            return [clean(x) for x in v]
        if isinstance(v, np.integer | int) and not isinstance(v, bool):
            return int(v)
        if isinstance(v, np.floating | float):
            return float(v)
        return v

    out = {
        str(int(im_id)): [{k: clean(v) for k, v in e.items()} for e in scene_gt_info[im_id]]
        for im_id in sorted(scene_gt_info)
    }
    write_json(path, out)


# --------------------------------------------------------------------------------------------
# Targets and results
# --------------------------------------------------------------------------------------------


def targets_file(dataset_dir: PathLike, split: str) -> Path:
    """Where the BOP19 targets of ``split`` are written: ``test_targets_bop19.json`` for the
    ``test`` split (BOP's name), ``<split>_targets_bop19.json`` for any other, so that two test
    splits of one dataset (e.g. ``test`` and ``test_occluded``) never share a file."""
    return Path(dataset_dir) / f"{split}_targets_bop19.json"


def default_targets(dataset_dir: PathLike, split: str) -> Path | None:
    """The targets file that goes with ``split``, or ``None``: ``<split>_targets_bop19.json``
    when present, else for a split named ``test*`` (BOP split types such as
    ``test_primesense``) the dataset's ``test_targets_bop19.json``."""
    own = targets_file(dataset_dir, split)
    if own.is_file():
        return own
    shared = Path(dataset_dir) / "test_targets_bop19.json"
    return shared if split.startswith("test") and shared.is_file() else None


def load_targets(path: PathLike) -> list[Target]:
    """Read ``test_targets_bop19.json`` (list of {scene_id, im_id, obj_id, inst_count})."""
    path = Path(path)
    data = load_json(path)
    if not isinstance(data, list):
        raise So3poseError(f"{path}: expected a JSON list of targets")
    out = []
    for i, e in enumerate(data):
        where = f"target {i}"
        try:
            out.append(
                Target(
                    scene_id=int(_get(path, where, e, "scene_id")),
                    im_id=int(_get(path, where, e, "im_id")),
                    obj_id=int(_get(path, where, e, "obj_id")),
                    inst_count=int(e.get("inst_count", 1)),
                )
            )
        except (TypeError, ValueError):
            raise So3poseError(f"{path}: {where}: ids must be integers") from None
    return out


def write_targets(path: PathLike, targets: Iterable[Target]) -> None:
    """Write targets as BOP ``test_targets_bop19.json``, atomically."""
    out = [
        {
            "im_id": int(t.im_id),
            "inst_count": int(t.inst_count),
            "obj_id": int(t.obj_id),
            "scene_id": int(t.scene_id),
        }
        for t in targets
    ]
    write_json(path, out)


def _is_rotation(R: np.ndarray, atol: float = 1e-2) -> bool:
    """Loose rotation check for results files (often written with ~6 digits; BOP uses R as is)."""
    return bool(
        np.all(np.isfinite(R))
        and np.allclose(R @ R.T, np.eye(3), atol=atol)
        and np.linalg.det(R) > 0.0
    )


RESULTS_COLUMNS = tuple(RESULTS_HEADER.split(","))


def _results_columns(path: Path, lineno: int, line: str) -> tuple[list[int], int] | None:
    """Header line -> (positions of the BOP columns, number of columns); None for a data row.

    A line whose first field is not an integer is a header. It must name every BOP column
    (any order; other columns are ignored), else So3poseError naming the missing ones.
    """
    names = [c.strip() for c in line.split(",")]
    try:
        int(names[0])
        return None
    except ValueError:
        pass
    missing = [c for c in RESULTS_COLUMNS if c not in names]
    if missing:
        raise So3poseError(
            f"{path}:{lineno}: header lacks the required column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)} (BOP results: {RESULTS_HEADER})"
        )
    repeated = sorted({c for c in RESULTS_COLUMNS if names.count(c) > 1})
    if repeated:
        raise So3poseError(f"{path}:{lineno}: header repeats the column {repeated[0]}")
    return [names.index(c) for c in RESULTS_COLUMNS], len(names)


def _parse_result_row(
    path: Path, lineno: int, line: str, layout: tuple[list[int], int] | None = None
) -> PoseEstimate:
    """One results row; ``layout``: :func:`_results_columns` of the header (None: BOP order)."""
    where = f"{path}:{lineno}"
    cols = line.split(",")
    n_cols, what = (7, RESULTS_HEADER) if layout is None else (layout[1], "as the header")
    if len(cols) != n_cols:
        raise So3poseError(
            f"{where}: expected {n_cols} comma-separated columns ({what}), got {len(cols)}"
        )
    if layout is not None:
        cols = [cols[i] for i in layout[0]]
    names = ("scene_id", "im_id", "obj_id")
    try:
        ids = [int(c.strip()) for c in cols[:3]]
    except ValueError:
        bad = next(n for n, c in zip(names, cols[:3], strict=True) if not c.strip().isdigit())
        raise So3poseError(f"{where}: {bad} is not an integer") from None
    values = {}
    for name, col, n in (("score", cols[3], 1), ("R", cols[4], 9), ("t", cols[5], 3)):
        parts = col.split()
        if len(parts) != n:
            raise So3poseError(f"{where}: {name} must hold {n} numbers, got {len(parts)}")
        try:
            values[name] = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            raise So3poseError(f"{where}: {name} is not numeric") from None
        if not np.all(np.isfinite(values[name])):
            raise So3poseError(f"{where}: {name} is not finite")
    try:
        time_s = float(cols[6])
    except ValueError:
        raise So3poseError(f"{where}: time is not numeric") from None
    R = values["R"].reshape(3, 3)
    if not _is_rotation(R):
        raise So3poseError(f"{where}: R is not a rotation matrix")
    return PoseEstimate(
        scene_id=ids[0],
        im_id=ids[1],
        obj_id=ids[2],
        score=float(values["score"][0]),
        R=R,
        t=values["t"] / MM,
        time=time_s,
    )


def read_results_csv(path: PathLike) -> list[PoseEstimate]:
    """Read a BOP results CSV (``scene_id,im_id,obj_id,score,R,t,time``, t in mm) -> metres.

    The header line is optional (without one the columns are in BOP order); with one, it must
    name every BOP column, in any order (others are ignored). Blank lines are skipped. A missing
    column, a wrong column count, a non-numeric field or an R that is not a rotation raises
    So3poseError naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise So3poseError(f"{path}: results file not found")
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise So3poseError(f"{path}: cannot read file ({e})") from e
    out = []
    layout: tuple[list[int], int] | None = None
    first = True
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if first:
            first = False
            layout = _results_columns(path, lineno, line)
            if layout is not None:
                continue
        out.append(_parse_result_row(path, lineno, line, layout))
    return out


def write_results_csv(path: PathLike, estimates: Iterable[PoseEstimate]) -> None:
    """Write estimates (m) as a BOP results CSV (t in mm), atomically."""
    lines = [RESULTS_HEADER]
    for e in estimates:
        R = " ".join(repr(float(v)) for v in np.asarray(e.R, dtype=np.float64).reshape(-1))
        t = " ".join(repr(float(v)) for v in np.asarray(e.t, dtype=np.float64).reshape(-1) * MM)
        time_s = -1.0 if e.time is None or not math.isfinite(e.time) else float(e.time)
        lines.append(
            f"{int(e.scene_id)},{int(e.im_id)},{int(e.obj_id)},{float(e.score)!r},{R},{t},{time_s!r}"
        )
    _atomic_write_text(path, "\n".join(lines) + "\n")


# --------------------------------------------------------------------------------------------
# Dataset layout
# --------------------------------------------------------------------------------------------


def split_dir(dataset_dir: PathLike, split: str) -> Path:
    """``dataset_dir/split``; raises So3poseError when it is not a folder."""
    d = Path(dataset_dir) / split
    if not d.is_dir():
        raise So3poseError(f"{d}: split folder not found (dataset {dataset_dir}, split {split!r})")
    return d


def scene_dir(dataset_dir: PathLike, split: str, scene_id: int) -> Path:
    """``dataset_dir/split/{scene_id:06d}`` (not checked)."""
    return Path(dataset_dir) / split / f"{int(scene_id):06d}"


def scene_ids(dataset_dir: PathLike, split: str) -> list[int]:
    """Sorted ids of the scene folders (all-digit names) of a split."""
    d = split_dir(dataset_dir, split)
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def models_dir_for_eval(dataset_dir: PathLike) -> Path:
    """``models_eval/`` when present (BOP scores with it), else ``models/``."""
    root = Path(dataset_dir)
    for name in ("models_eval", "models"):
        if (root / name / "models_info.json").is_file():
            return root / name
    raise So3poseError(f"{root}: no models_eval/models_info.json or models/models_info.json")
