"""Write a stage-2 checkpoint (``so3pose.stage2``) from a ``learned_rotations.py`` run.

The crop network of the run's ``checkpoint.pt`` with the object ids and keypoints of the
dataset it was trained on, in the file ``so3pose.Estimator`` attaches to a stage-1 checkpoint:
``<run>/stage2.pt`` of a run folder, or ``<name>.stage2.pt`` beside ``<name>.pt``.

    python benchmarks/experiments/export_crop_stage.py --run RUNS/vn --data DATA \\
        --out src/so3pose/assets/demo_small.stage2.pt
"""

import argparse
import sys
from pathlib import Path

import torch

from so3pose.data import bop
from so3pose.errors import So3poseError
from so3pose.keypoints import keypoints_with_centre, load_or_compute_keypoints
from so3pose.models.crop_nets import make_crop_net
from so3pose.stage2 import CropStage, save_crop_stage


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="learned_rotations.py run folder")
    ap.add_argument("--data", required=True, help="the BOP dataset it was trained on")
    ap.add_argument("--out", required=True, help="stage-2 checkpoint to write")
    ap.add_argument("--points", type=int, default=128, help="points per crop (as trained)")
    args = ap.parse_args()
    ckpt = Path(args.run) / "checkpoint.pt"
    try:
        if not ckpt.is_file():
            raise So3poseError(f"--run {args.run}: no checkpoint.pt")
        models = Path(args.data) / "models"
        ids = sorted(bop.load_models_info(models / "models_info.json"))
        kps = load_or_compute_keypoints(models, ids, 8)
        kp = {o: keypoints_with_centre(kps[o]) for o in ids}
        doc = torch.load(ckpt, map_location="cpu", weights_only=True)
        net = make_crop_net(doc["candidate"], len(ids), kp[ids[0]].shape[0])
        net.load_state_dict(doc["net"])
        save_crop_stage(args.out, CropStage(net, ids, kp, args.points, doc["candidate"]))
    except So3poseError as e:
        sys.exit(f"export_crop_stage.py: {e}")
    print(f"wrote {args.out}: {doc['candidate']} crop network, step {doc['step']}, "
          f"{doc['cpu_used'] / 60:.1f} CPU-min, objects {ids}")  # fmt: skip


if __name__ == "__main__":
    main()
