"""Score pose estimates against a BOP split: the ADD family and BOP 2019 MSSD / MSPD recalls.

Protocol (DESIGN §5, and the BOP 2019 evaluation of bop_toolkit ``eval_calc_errors.py`` /
``eval_calc_scores.py`` / ``pose_matching.py`` with ``visib_gt_min = -1``, ``n_top = -1``):

- Targets: ``targets_path``, else the split's BOP19 targets file when present
  (``<dataset>/<split>_targets_bop19.json``, or ``test_targets_bop19.json`` for a ``test*``
  split), else every ground-truth instance of the split.
- Per target (scene, image, object, inst_count k): the k most visible ground-truth instances of
  the object (``visib_fract``, ties in file order) are the valid ones; the k highest-scoring
  estimates are considered (missing ones are failures, never skipped).
- Model points: all vertices of ``models_eval/`` when present, else ``models/``; the diameter
  and symmetries come from that folder's ``models_info.json``.
- MSSD / MSPD: each estimate has an error w.r.t. every ground-truth instance of its object in
  the image (MSSD = inf when the translations are a diameter apart or more). For every
  threshold (MSSD: 0.05..0.5 x diameter; MSPD: 5..50 px x width / 640), estimates in order of
  decreasing score take the unmatched valid instance with the lowest error below the threshold.
  Recall = matches / valid instances, pooled; AR = mean recall over the thresholds.
- ADD family: estimates in order of decreasing score take the unmatched valid instance with the
  lowest ADD(-S) (for k = 1: the highest-scoring estimate). One ADD, ADD-S and ADD(-S) per valid
  instance (inf when unmatched). AUC (VOCap, 0.1 m) per object and pooled ("all");
  ADD(-S)-0.1d = percent with ADD(-S) < 0.1 x diameter.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from so3pose import metrics
from so3pose.data import bop
from so3pose.errors import So3poseError

MSSD_THRESHOLDS = np.arange(0.05, 0.51, 0.05)  # x diameter (as bop_toolkit)
MSPD_THRESHOLDS = np.arange(5, 51, 5)  # px at width 640 (as bop_toolkit)
ADD_KEYS = ("add_auc", "adds_auc", "add_s_auc", "add_s_01d")
OBJECT_KEYS = ("n",) + ADD_KEYS + ("mssd_recall", "mspd_recall")
IMAGE_DIRS = ("rgb", "gray", "depth")
ADD_ATTRS = ("add", "adds", "add_s")


@dataclass
class _Obj:
    info: bop.ModelInfo
    pts: np.ndarray
    syms: list[dict]
    symmetric: bool


@dataclass
class _Tally:
    """Per-object accumulators."""

    add: list[float] = field(default_factory=list)
    adds: list[float] = field(default_factory=list)
    add_s: list[float] = field(default_factory=list)
    diameter: float = 0.0
    n_valid: int = 0
    mssd_tp: np.ndarray = field(default_factory=lambda: np.zeros(len(MSSD_THRESHOLDS)))
    mspd_tp: np.ndarray = field(default_factory=lambda: np.zeros(len(MSPD_THRESHOLDS)))


def image_width(dataset_dir: Path, split: str, scene_ids: Iterable[int]) -> int:
    """Width in pixels: first rgb/gray/depth image of the split, else camera.json, else 640."""
    from PIL import Image

    for sid in scene_ids:
        for sub in IMAGE_DIRS:
            d = bop.scene_dir(dataset_dir, split, sid) / sub
            if not d.is_dir():
                continue
            for p in sorted(d.iterdir()):
                try:
                    with Image.open(p) as im:
                        return int(im.size[0])
                except (OSError, ValueError):
                    continue
    cam = Path(dataset_dir) / "camera.json"
    if cam.is_file():
        data = bop.load_json(cam)
        if isinstance(data, dict) and "width" in data:
            return int(data["width"])
    return 640


def _targets_from_gt(dataset_dir: Path, split: str) -> list[bop.Target]:
    out = []
    for sid in bop.scene_ids(dataset_dir, split):
        gt = bop.load_scene_gt(bop.scene_dir(dataset_dir, split, sid) / "scene_gt.json")
        for im_id in sorted(gt):
            counts: dict[int, int] = defaultdict(int)
            for g in gt[im_id]:
                counts[g.obj_id] += 1
            out += [bop.Target(sid, im_id, o, c) for o, c in sorted(counts.items())]
    return out


def resolve_targets(
    dataset_dir: Path, split: str, targets_path: str | Path | None
) -> list[bop.Target]:
    """Targets from ``targets_path``, else the split's bop19 file
    (:func:`so3pose.data.bop.default_targets`), else every ground-truth instance."""
    if targets_path is not None:
        return bop.load_targets(targets_path)
    default = bop.default_targets(dataset_dir, split)
    if default is not None:
        return bop.load_targets(default)
    return _targets_from_gt(Path(dataset_dir), split)


def _load_objects(
    models_dir: Path, obj_ids: Iterable[int], symmetric_ids: Sequence[int] | None
) -> dict[int, _Obj]:
    infos = bop.load_models_info(models_dir / "models_info.json")
    objs = {}
    for obj_id in sorted(set(obj_ids)):
        if obj_id not in infos:
            raise So3poseError(f"{models_dir / 'models_info.json'}: no entry for object {obj_id}")
        info = infos[obj_id]
        pts = bop.load_model(models_dir, obj_id).vertices
        sym = info.is_symmetric if symmetric_ids is None else obj_id in set(symmetric_ids)
        objs[obj_id] = _Obj(info, pts, metrics.symmetry_transforms(info), sym)
    return objs


def check_matches(
    estimates: Sequence[bop.PoseEstimate], targets: Sequence[bop.Target], source: str = "results"
) -> str | None:
    """Check that the estimates belong to the targets' (scene, image, object) triples.

    Args:
        estimates: the result rows.
        targets: the split's targets (:func:`resolve_targets`).
        source: what the rows are, for the messages (e.g. the results file).

    Returns:
        None, or a one-line warning with the counts when fewer than half of the rows match.

    Raises:
        So3poseError: there are rows but none matches (e.g. the results of another split).
    """
    if not estimates:
        return None
    keys = {(t.scene_id, t.im_id, t.obj_id) for t in targets}
    rows = [(e.scene_id, e.im_id, e.obj_id) for e in estimates]
    n_match = sum(r in keys for r in rows)
    if 2 * n_match >= len(rows):
        return None
    s, i, o = next(r for r in rows if r not in keys)
    counts = (
        f"{n_match} of the {len(rows)} rows of {source} match a target (scene, image, object) "
        f"of the split ({len(keys)} targets; first unmatched row: scene {s} image {i} object {o})"
    )
    if n_match == 0:
        raise So3poseError(f"{counts}: results of another split or dataset?")
    return f"warning: only {counts}; the others are not scored"


def symmetric_ids_of(dataset_dir: str | Path, symmetric_ids: Sequence[int] | None = None) -> list:
    """``symmetric_ids`` when given, else the objects with symmetries in the scoring models_info."""
    if symmetric_ids is not None:
        return sorted(int(i) for i in symmetric_ids)
    infos = bop.load_models_info(bop.models_dir_for_eval(dataset_dir) / "models_info.json")
    return sorted(o for o, info in infos.items() if info.is_symmetric)


def _check_image(d: Path, im_id: int, scene_gt, scene_info, scene_cam) -> None:
    for name, table in (("scene_gt", scene_gt), ("scene_gt_info", scene_info),
                        ("scene_camera", scene_cam)):  # fmt: skip
        if im_id not in table:
            raise So3poseError(f"{d / (name + '.json')}: no entry for image {im_id}")
    if len(scene_info[im_id]) != len(scene_gt[im_id]):
        raise So3poseError(
            f"{d / 'scene_gt_info.json'}: image {im_id} has {len(scene_info[im_id])} entries, "
            f"scene_gt.json has {len(scene_gt[im_id])}"
        )


def _greedy_match(errors: np.ndarray, valid: np.ndarray, threshold: float) -> int:
    """BOP greedy matching; ``errors`` (E, G) with estimates sorted by score. Returns #matches."""
    matched = np.zeros(errors.shape[1], dtype=bool)
    for row in errors:
        best, best_err = -1, threshold
        for g, err in enumerate(row):
            if valid[g] and not matched[g] and err < best_err:
                best, best_err = g, err
        if best >= 0:
            matched[best] = True
    return int(matched.sum())


def _score_target(tally, obj, K, ests, gts, visib, k, width) -> None:
    """Accumulate one target: ``ests`` sorted by score, ``gts`` every instance of the object."""
    order = sorted(range(len(gts)), key=lambda g: visib[g], reverse=True)
    valid = np.zeros(len(gts), dtype=bool)
    valid[order[:k]] = True
    ests = ests[:k]
    tally.n_valid += int(valid.sum())
    diam = obj.info.diameter
    e_mssd = np.full((len(ests), len(gts)), np.inf)
    e_mspd = np.full((len(ests), len(gts)), np.inf)
    e_adds = np.full((len(ests), len(gts)), np.inf)
    trees: dict[
        int, metrics.EstimateTree
    ] = {}  # ADD-S: one KD-tree of each posed estimate, built once

    def tree(i: int) -> metrics.EstimateTree:
        if i not in trees:
            trees[i] = metrics.estimate_tree(ests[i].R, ests[i].t, obj.pts)
        return trees[i]

    for i, e in enumerate(ests):
        for j, g in enumerate(gts):  # errors vs every instance, as BOP
            if np.linalg.norm(e.t - g.t) < diam:
                e_mssd[i, j] = metrics.mssd(e.R, e.t, g.R, g.t, obj.pts, obj.syms)
            with np.errstate(divide="ignore", invalid="ignore"):  # points behind the camera
                e_mspd[i, j] = metrics.mspd(e.R, e.t, g.R, g.t, obj.pts, K, obj.syms)
            e_adds[i, j] = metrics.add_s(e.R, e.t, g.R, g.t, obj.pts, obj.symmetric,
                                         tree(i) if obj.symmetric else None)  # fmt: skip
    for n, th in enumerate(MSSD_THRESHOLDS):
        tally.mssd_tp[n] += _greedy_match(e_mssd / diam, valid, float(th))
    for n, th in enumerate(MSPD_THRESHOLDS):
        tally.mspd_tp[n] += _greedy_match(e_mspd * (640.0 / width), valid, float(th))
    # ADD family: greedy by score on ADD(-S), no threshold.
    taken = np.zeros(len(gts), dtype=bool)
    pair = {}
    for i in range(len(ests)):
        cand = [j for j in range(len(gts)) if valid[j] and not taken[j]]
        if cand:
            j = min(cand, key=lambda c: e_adds[i, c])
            taken[j] = True
            pair[j] = i
    for j in (int(v) for v in np.flatnonzero(valid)):
        if j in pair:
            e, g = ests[pair[j]], gts[j]
            tally.add.append(metrics.add(e.R, e.t, g.R, g.t, obj.pts))
            tally.adds.append(metrics.adds(e.R, e.t, g.R, g.t, obj.pts, tree(pair[j])))
            tally.add_s.append(float(e_adds[pair[j], j]))
        else:
            tally.add.append(np.inf)
            tally.adds.append(np.inf)
            tally.add_s.append(np.inf)


def _add_numbers(add, adds, add_s, thresholds) -> dict[str, float]:
    add_s = np.asarray(add_s, dtype=np.float64)
    return {
        "add_auc": metrics.auc_vocap(add),
        "adds_auc": metrics.auc_vocap(adds),
        "add_s_auc": metrics.auc_vocap(add_s),
        "add_s_01d": float(100.0 * np.mean(add_s < thresholds)) if add_s.size else 0.0,
    }


def _report(tallies: dict[int, _Tally]) -> dict:
    per_object: dict[str, dict] = {}
    for obj_id, t in sorted(tallies.items()):
        if t.n_valid == 0:
            continue
        row: dict = {"n": t.n_valid}
        row.update(_add_numbers(t.add, t.adds, t.add_s, 0.1 * t.diameter))
        row["mssd_recall"] = float(100.0 * np.mean(t.mssd_tp / t.n_valid))
        row["mspd_recall"] = float(100.0 * np.mean(t.mspd_tp / t.n_valid))
        per_object[str(obj_id)] = row
    rows = list(per_object.values())
    mean = {k: (float(np.mean([r[k] for r in rows])) if rows else 0.0) for k in OBJECT_KEYS}
    mean["n"] = int(sum(r["n"] for r in rows))
    valid = [t for t in tallies.values() if t.n_valid]
    th = np.concatenate([np.full(len(t.add_s), 0.1 * t.diameter) for t in valid] + [np.zeros(0)])
    cat: list[list[float]] = [[e for t in valid for e in getattr(t, a)] for a in ADD_ATTRS]
    n_all = sum(t.n_valid for t in valid)
    mssd_tp = sum((t.mssd_tp for t in valid), np.zeros(len(MSSD_THRESHOLDS)))
    mspd_tp = sum((t.mspd_tp for t in valid), np.zeros(len(MSPD_THRESHOLDS)))
    bop19 = {
        "AR_MSSD": float(np.mean(mssd_tp / n_all)) if n_all else 0.0,
        "AR_MSPD": float(np.mean(mspd_tp / n_all)) if n_all else 0.0,
    }
    return {
        "per_object": per_object,
        "mean": mean,
        "all": _add_numbers(cat[0], cat[1], cat[2], th),
        "bop19": bop19,
    }


def score_estimates(
    dataset_dir: str | Path,
    split: str,
    estimates: list[bop.PoseEstimate],
    targets_path: str | Path | None = None,
    symmetric_ids: Sequence[int] | None = None,
) -> dict:
    """Score estimates (metres) against a BOP split; see the module docstring for the protocol.

    The report of :func:`score_estimates_with_errors` (same arguments), without the errors.
    """
    report, _ = score_estimates_with_errors(
        dataset_dir, split, estimates, targets_path, symmetric_ids
    )
    return report


def score_estimates_with_errors(
    dataset_dir: str | Path,
    split: str,
    estimates: list[bop.PoseEstimate],
    targets_path: str | Path | None = None,
    symmetric_ids: Sequence[int] | None = None,
) -> tuple[dict, dict[str, np.ndarray]]:
    """Score estimates (metres) against a BOP split, and return the per-instance ADD errors too.

    Args:
        dataset_dir: BOP dataset root (``models*/``, ``<split>/``, targets file).
        split: split folder name, e.g. ``"test"``.
        estimates: pose estimates (e.g. :func:`so3pose.data.bop.read_results_csv`).
        targets_path: BOP 2019 targets file; default as in :func:`resolve_targets`.
        symmetric_ids: objects scored with ADD-S in ADD(-S); default: those with symmetries
            in ``models_info.json``. (MSSD / MSPD always use the models' symmetries.)

    Returns:
        ``(report, errors)``. Report dict with the keys of DESIGN §6: ``per_object`` ({obj_id
        str: {n, add_auc, adds_auc, add_s_auc, add_s_01d, mssd_recall, mspd_recall}}),
        ``mean``, ``all`` (pooled ADD numbers), ``bop19`` ({AR_MSSD, AR_MSPD} in [0, 1]);
        everything else in percent. ``errors``: ``{"ADD", "ADD-S", "ADD(-S)"}`` -> (n,) metres,
        one per scored ground-truth instance pooled over objects (``inf`` when unmatched), the
        values the AUC and 0.1d numbers are computed from.
    """
    root = Path(dataset_dir)
    bop.split_dir(root, split)
    targets = resolve_targets(root, split, targets_path)
    objs = _load_objects(bop.models_dir_for_eval(root), [t.obj_id for t in targets], symmetric_ids)
    by_key: dict[tuple[int, int, int], list[bop.PoseEstimate]] = defaultdict(list)
    for e in estimates:
        by_key[(e.scene_id, e.im_id, e.obj_id)].append(e)
    by_scene: dict[int, dict[tuple[int, int], bop.Target]] = defaultdict(dict)
    for t in targets:  # a repeated (scene, image, object) counts once (the last, as BOP)
        by_scene[t.scene_id][(t.im_id, t.obj_id)] = t
    width = image_width(root, split, sorted(by_scene))
    tallies = {o: _Tally(diameter=objs[o].info.diameter) for o in objs}
    progress = tqdm(total=sum(len(v) for v in by_scene.values()), desc="scoring", unit="target",
                    disable=None, leave=False)  # fmt: skip
    for sid in sorted(by_scene):
        d = bop.scene_dir(root, split, sid)
        scene_gt = bop.load_scene_gt(d / "scene_gt.json")
        scene_info = bop.load_scene_gt_info(d / "scene_gt_info.json")
        scene_cam = bop.load_scene_camera(d / "scene_camera.json")
        for t in by_scene[sid].values():
            _check_image(d, t.im_id, scene_gt, scene_info, scene_cam)
            idx = [j for j, g in enumerate(scene_gt[t.im_id]) if g.obj_id == t.obj_id]
            gts = [scene_gt[t.im_id][j] for j in idx]
            visib = [float(scene_info[t.im_id][j]["visib_fract"]) for j in idx]
            ests = sorted(by_key.get((sid, t.im_id, t.obj_id), []), key=lambda e: e.score,
                          reverse=True)  # fmt: skip
            K = scene_cam[t.im_id].K
            _score_target(tallies[t.obj_id], objs[t.obj_id], K, ests, gts, visib, t.inst_count,
                          width)  # fmt: skip
            progress.update()
    progress.close()
    return _report(tallies), _pooled_errors(tallies)


def _pooled_errors(tallies: dict[int, _Tally]) -> dict[str, np.ndarray]:
    names = {"add": "ADD", "adds": "ADD-S", "add_s": "ADD(-S)"}
    ordered = [tallies[o] for o in sorted(tallies) if tallies[o].n_valid]
    return {
        names[a]: np.asarray([e for t in ordered for e in getattr(t, a)], dtype=np.float64)
        for a in ADD_ATTRS
    }


def format_table(
    report: dict, symmetric_ids: Iterable[int] = (), names: dict[int, str] | None = None
) -> str:
    """Per-object table in the layout of the papers' tables (percent; symmetric objects ``*``).

    Columns: object, n, ADD-S AUC, ADD(-S) AUC, ADD(-S)-0.1d, MSSD and MSPD average recall;
    then the mean over objects and the pooled "All" row (its MSSD / MSPD are the BOP 2019
    AR_MSSD / AR_MSPD, in percent).
    """
    sym = {int(s) for s in symmetric_ids}
    names = names or {}
    cols = ("ADD-S AUC", "ADD(-S) AUC", "ADD(-S)-0.1d", "MSSD AR", "MSPD AR")
    keys = ("adds_auc", "add_s_auc", "add_s_01d", "mssd_recall", "mspd_recall")
    head = f"{'Object':<20}{'n':>7}" + "".join(f"{c:>14}" for c in cols)
    rule = "-" * len(head)

    def row(label: str, r: dict, n: int) -> str:
        return f"{label:<20}{n:>7}" + "".join(f"{float(r[k]):14.2f}" for k in keys)

    lines = [head, rule]
    for key, r in report["per_object"].items():
        obj_id = int(key)
        label = f"{obj_id:02d} {names.get(obj_id, '')}".rstrip() + ("*" if obj_id in sym else "")
        lines.append(row(label, r, r["n"]))
    lines.append(rule)
    n_all = report["mean"]["n"]
    lines.append(row("Mean", report["mean"], n_all))
    b = report["bop19"]
    pooled = {**report["all"], "mssd_recall": 100 * b["AR_MSSD"], "mspd_recall": 100 * b["AR_MSPD"]}
    lines.append(row("All", pooled, n_all))
    lines.append(f"BOP19: AR_MSSD {b['AR_MSSD']:.4f}  AR_MSPD {b['AR_MSPD']:.4f}")
    lines.append("AUC: VOCap on [0, 0.1 m]; 0.1d: ADD(-S) < 0.1 x diameter; *: ADD-S in ADD(-S)")
    return "\n".join(lines)
