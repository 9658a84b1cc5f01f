"""Per-object keypoint / centre offset errors of a checkpoint on 40 frames of a BOP test split.

Usage::

    python benchmarks/experiments/offset_errors.py CHECKPOINT.pt DATASET
    # as run: the shipped demo_small.pt weights on 2000+200 demo renders

Prints, per class, the number of points, the mean L1 error (m) of the keypoint and centre
offsets on the points of that class, and the mean L1 magnitude of the keypoint targets.
"""

import argparse

import numpy as np
import torch

from so3pose.data.bop_images import BopSplit
from so3pose.data.dataset import PoseDataset, collate
from so3pose.keypoints import load_or_compute_keypoints
from so3pose.models import build_model_from_config


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint", help="checkpoint file (.pt)")
    p.add_argument("dataset", help="BOP dataset folder with a test split of at least 40 frames")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    ck = torch.load(args.checkpoint, weights_only=True, map_location="cpu")
    cfg = ck["model_config"]
    m = build_model_from_config(cfg)
    m.load_state_dict(ck["model"])
    m.eval()
    ds = args.dataset
    split = BopSplit(ds, "test")
    obj_ids = sorted(split.models_info)
    kps = load_or_compute_keypoints(f"{ds}/models", obj_ids, 8, cache_path=None)
    data = PoseDataset([split], obj_ids, kps, 1024, augment=False, seed=0, image_scale=0.5)
    err = {c: [] for c in range(1, 7)}
    cerr = {c: [] for c in range(1, 7)}
    mag = {c: [] for c in range(1, 7)}
    with torch.no_grad():
        for i in range(0, 40, 4):
            b = collate([data[j] for j in range(i, i + 4)])
            o = m(b)
            e = (o["kp_ofst"] - b["kp_ofst"]).abs().sum(-1).mean(1)  # B,N
            ce = (o["ctr_ofst"] - b["ctr_ofst"]).abs().sum(-1).mean(1)
            mg = b["kp_ofst"].abs().sum(-1).mean(1)
            for c in range(1, 7):
                sel = b["labels"] == c
                err[c] += e[sel].tolist()
                cerr[c] += ce[sel].tolist()
                mag[c] += mg[sel].tolist()
    for c in range(1, 7):
        print(
            c,
            len(err[c]),
            f"kp {np.mean(err[c]):.4f} ctr {np.mean(cerr[c]):.4f} |target| {np.mean(mag[c]):.4f}",
        )


if __name__ == "__main__":
    main()
