"""ADD(-S)-0.1d of a BOP results file by the targets' visible fraction.

Usage::

    python benchmarks/experiments/by_visibility.py DATASET RESULTS.csv [--split test]

Each target (inst_count 1) takes the visible fraction of the most visible ground-truth instance of
its object in the image (``scene_gt_info.json``, the instance the scoring matches first); every
bin is scored by :func:`so3pose.scoring.score_estimates` on that subset of the targets, so the
numbers are the pooled ("All") ADD(-S)-0.1d of ``so3pose score``.
"""

import argparse
import tempfile
from collections import defaultdict
from pathlib import Path

from so3pose import scoring
from so3pose.data import bop
from so3pose.errors import So3poseError

BINS = ((0.0, 0.5), (0.5, 0.7), (0.7, 0.9), (0.9, 1.01))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("results")
    p.add_argument("--split", default="test")
    args = p.parse_args()
    root = Path(args.dataset)
    targets = scoring.resolve_targets(root, args.split, None)
    visib: dict[tuple[int, int, int], float] = defaultdict(float)
    for sid in {t.scene_id for t in targets}:
        sdir = bop.scene_dir(root, args.split, sid)
        gt = bop.load_scene_gt(sdir / "scene_gt.json")
        info = bop.load_scene_gt_info(sdir / "scene_gt_info.json")
        for im_id, insts in gt.items():
            for inst, inf in zip(insts, info[im_id], strict=True):
                key = (sid, im_id, inst.obj_id)
                visib[key] = max(visib[key], float(inf["visib_fract"]))
    estimates = bop.read_results_csv(args.results)
    with tempfile.TemporaryDirectory() as tmp:
        for lo, hi in BINS:
            subset = [t for t in targets if lo <= visib[(t.scene_id, t.im_id, t.obj_id)] < hi]
            if not subset:
                continue
            path = Path(tmp) / f"targets_{lo}.json"
            bop.write_targets(path, subset)
            report = scoring.score_estimates(root, args.split, estimates, targets_path=path)
            close = "]" if hi > 1 else ")"
            print(f"visible fraction [{lo:.1f}, {min(hi, 1.0):.1f}{close}: {len(subset):4d} "
                  f"targets, ADD(-S)-0.1d {report['all']['add_s_01d']:.1f} %")  # fmt: skip


if __name__ == "__main__":
    try:
        main()
    except So3poseError as e:
        raise SystemExit(f"by_visibility: error: {e}") from None
