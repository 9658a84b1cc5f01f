"""Per object: sampled points on it, the network's point recall / precision, targets never found.

Usage::

    python benchmarks/experiments/points_on_objects.py RUN DATASET [--split test] [--points N]

Each frame is sampled as evaluation samples it (seed 0; ``--points`` above the training count
runs the network in passes, as ``so3pose evaluate --points``). Per object: the median number of
sampled points in its visible masks, recall and precision of the points labelled as it, and the
frames where fewer than 3 points are labelled as it (the pose step then finds nothing).
"""

import argparse

import numpy as np
import torch

from so3pose import Estimator
from so3pose.data.bop_images import BopSplit
from so3pose.data.dataset import collate, make_sample
from so3pose.errors import So3poseError
from so3pose.pose import DEFAULT_MIN_POINTS, labels_from_logits


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run")
    p.add_argument("dataset")
    p.add_argument("--split", default="test")
    p.add_argument("--points", type=int, default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    est = Estimator.from_checkpoint(args.run, device="cpu")
    est.n_points = args.points or est.n_points
    split = BopSplit(args.dataset, args.split)
    rows = []  # (obj_id, points on it, correctly labelled, labelled as it)
    for i in range(len(split)):
        f = split[i]
        s = make_sample(f, est.obj_ids, est.keypoints_dict, est.n_points,
                        np.random.default_rng(0), est.image_scale)  # fmt: skip
        out = est.network_outputs(collate([s]))
        pred = labels_from_logits(out["seg_logits"][0])[0].numpy()
        true = s["labels"].numpy()
        present = {x.obj_id for x in f.instances}
        for c, o in est.cls_to_obj.items():
            if o in present:
                on, lab = true == c, pred == c
                rows.append((o, on.sum(), (on & lab).sum(), lab.sum()))
    r = np.array(rows)
    for o in np.unique(r[:, 0]):
        x = r[r[:, 0] == o]
        print(f"obj {o:3d}: {len(x):4d} frames, median points on it {np.median(x[:, 1]):5.0f}, "
              f"recall {x[:, 2].sum() / max(x[:, 1].sum(), 1):.2f}, "
              f"precision {x[:, 2].sum() / max(x[:, 3].sum(), 1):.2f}, "
              f"not found {(x[:, 3] < DEFAULT_MIN_POINTS).sum()}")  # fmt: skip
    print(f"not found in all: {(r[:, 3] < DEFAULT_MIN_POINTS).sum()} of {len(r)}")


if __name__ == "__main__":
    try:
        main()
    except So3poseError as e:
        raise SystemExit(f"points_on_objects: error: {e}") from None
