"""Where a run's poses go wrong: stage 1's labels and centres, and the estimates' position errors.

Usage::

    python benchmarks/experiments/stage1_labels.py --run RUN --dataset DATA [--split test]
        [--images 50] [--results RESULTS.csv]

Part 1 (``--images`` frames of the split, stage 1 alone, the run's sampling): a sampled point
lies on an object when it is within ``--on-dist`` of the posed model points of that ground-truth
instance. Per object: the share of its points labelled as it ("right"), the share of the points
labelled as it that lie on no instance of it ("off"), and the frames where stage 1's centre (the
mean-shift mode of its centre votes, the centre stage 2 cuts its crop around) is more than
``--far`` from the truth, with what those points were labelled as.

Part 2 (``--results``, a BOP results file of the run, e.g. ``<eval>/so3pose_data-test.csv``): per
object, targets without an estimate, and estimates whose translation is more than ``--far`` off,
split into the error along the viewing ray and across it (an estimate on another object is far
across).
"""

import argparse
import collections
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from so3pose import scoring
from so3pose.data import bop
from so3pose.data.bop_images import BopSplit
from so3pose.errors import So3poseError
from so3pose.estimator import Estimator
from so3pose.stage2 import _stage1_centres


def stage1_labels(args: argparse.Namespace) -> None:
    est = Estimator.from_checkpoint(args.run, device="cpu", stage2=False)
    split = BopSplit(args.dataset, args.split, load_masks=False)
    cls_of = {o: c for c, o in est.cls_to_obj.items()}
    rows: dict[int, list[tuple]] = collections.defaultdict(list)
    for i, frame in enumerate(split):
        if i >= args.images:
            break
        batch = est.frame_batch(frame.rgb, frame.depth, frame.K)
        out = est.network_outputs(batch)
        pts = batch["points"][0].numpy().astype(np.float64)
        lab = out["seg_logits"][0].argmax(0).numpy()
        on_obj = np.zeros(len(pts), np.int64)  # BOP obj_id of the instance a point lies on
        for inst in frame.instances:
            if inst.obj_id in est.model_points:
                tree = cKDTree(est.model_points[inst.obj_id] @ inst.R.T + inst.t)
                on_obj[tree.query(pts)[0] < args.on_dist] = inst.obj_id
        classes = [int(c) for c in np.unique(lab) if c]
        modes = _stage1_centres(pts, out["ctr_ofst"][0].double(), lab, classes) if classes else []
        centre = dict(zip(classes, modes, strict=True))
        for inst in frame.instances:
            c = cls_of.get(inst.obj_id)
            if c is None:
                continue
            on, mine = on_obj == inst.obj_id, lab == c
            off = mine & ~on
            d = np.linalg.norm(centre[c] - inst.t) if c in centre else np.inf
            taken_as = collections.Counter(est.cls_to_obj.get(int(x), 0) for x in lab[on])
            rows[inst.obj_id].append((on.sum(), (on & mine).sum(), mine.sum(), off.sum(), d,
                                      taken_as.most_common(3)))  # fmt: skip
    print(f"stage 1 labels, {min(args.images, len(split))} frames of {args.split} "
          f"(obj_id 0: background)")  # fmt: skip
    print(f"{'obj':>4} {'n':>4} {'points on it':>12} {'right':>6} {'off':>6} {'centre far':>10}")
    for o, v in sorted(rows.items()):
        a = np.array([r[:5] for r in v], np.float64)
        far = a[:, 4] > args.far
        right = a[:, 1].sum() / max(a[:, 0].sum(), 1)
        off = a[:, 3].sum() / max(a[:, 2].sum(), 1)
        n_on = a[:, 0].mean()
        print(f"{o:4d} {len(v):4d} {n_on:12.0f} {right:6.2f} {off:6.2f} {int(far.sum()):10d}")
        for r in [r for r in v if r[4] > args.far][: args.show]:
            print(f"       centre {r[4] * 100:5.1f} cm off: its {r[0]} points taken as {r[5]}")


def estimate_errors(args: argparse.Namespace) -> None:
    root = Path(args.dataset)
    best: dict[tuple[int, int, int], bop.PoseEstimate] = {}
    for est in bop.read_results_csv(args.results):  # t in metres
        key = (est.scene_id, est.im_id, est.obj_id)
        if key not in best or est.score > best[key].score:
            best[key] = est
    errs: dict[int, list[tuple[float, float]]] = collections.defaultdict(list)
    missing: collections.Counter = collections.Counter()
    targets = scoring.resolve_targets(root, args.split, None)
    gts = {}
    for sid in {t.scene_id for t in targets}:
        gts[sid] = bop.load_scene_gt(bop.scene_dir(root, args.split, sid) / "scene_gt.json")
    for t in targets:
        insts = [g for g in gts[t.scene_id][t.im_id] if g.obj_id == t.obj_id]
        hit = best.get((t.scene_id, t.im_id, t.obj_id))
        if hit is None or not insts:
            missing[t.obj_id] += 1
            continue
        t_gt = np.asarray(insts[0].t, np.float64)  # metres
        d = hit.t - t_gt
        ray = t_gt / np.linalg.norm(t_gt)
        errs[t.obj_id].append((float(d @ ray), float(np.linalg.norm(d - (d @ ray) * ray))))
    print(f"\nestimates of {args.results} (the top-scoring one per target)")
    print(f"{'obj':>4} {'targets':>7} {'none':>5} {'far':>5} {'along ray, median cm':>21} "
          f"{'across, median cm':>18}")  # fmt: skip
    for o in sorted(set(errs) | set(missing)):
        e = np.array(errs.get(o, []), np.float64).reshape(-1, 2)
        far = np.hypot(e[:, 0], e[:, 1]) > args.far
        along = np.median(e[far, 0]) * 100 if far.any() else float("nan")
        across = np.median(e[far, 1]) * 100 if far.any() else float("nan")
        print(f"{o:4d} {len(e) + missing[o]:7d} {missing[o]:5d} {int(far.sum()):5d} "
              f"{along:21.1f} {across:18.1f}")  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True, help="run folder or checkpoint (stage 1)")
    p.add_argument("--dataset", required=True, help="BOP dataset folder")
    p.add_argument("--split", default="test")
    p.add_argument("--images", type=int, default=50, help="frames for part 1 (0: skip it)")
    p.add_argument("--results", help="BOP results file of the run for part 2")
    p.add_argument("--on-dist", type=float, default=0.006, help="metres, point on an instance")
    p.add_argument("--far", type=float, default=0.03, help="metres, a centre or estimate far off")
    p.add_argument("--show", type=int, default=3, help="far-off frames listed per object")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.images > 0:
        stage1_labels(args)
    if args.results:
        estimate_errors(args)


if __name__ == "__main__":
    try:
        main()
    except So3poseError as e:
        raise SystemExit(f"stage1_labels: error: {e}") from None
