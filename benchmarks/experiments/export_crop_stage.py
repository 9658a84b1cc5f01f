"""Write a stage-2 checkpoint (``so3pose.stage2``) from a ``learned_rotations.py`` run.

The crop network of the run's ``checkpoint.pt`` with its object ids and keypoints, in the file
``so3pose.Estimator`` attaches to a stage-1 checkpoint: ``<run>/stage2.pt`` of a run folder, or
``<name>.stage2.pt`` beside ``<name>.pt`` (:func:`so3pose.engine.train_crops.stage_from_state`).
``so3pose train --stage 2`` writes that file itself; this is for the harness's runs. States
written before the training moved into the package do not name their objects: ``--data`` then
gives them (the dataset the run was trained on).

    python benchmarks/experiments/export_crop_stage.py --run RUNS/vn --data DATA \\
        --out src/so3pose/assets/demo_small.stage2.pt
"""

import argparse
import sys
from pathlib import Path

from so3pose.config import CropTrainConfig
from so3pose.engine.train_crops import load_crop_objects, stage_from_state
from so3pose.errors import So3poseError
from so3pose.stage2 import save_crop_stage


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="learned_rotations.py run folder")
    ap.add_argument("--data", help="the BOP dataset it was trained on (for older states)")
    ap.add_argument("--out", required=True, help="stage-2 checkpoint to write")
    ap.add_argument("--points", type=int, default=None, help="points per crop (default: trained)")
    args = ap.parse_args()
    try:
        objects = load_crop_objects(CropTrainConfig([args.data], args.run)) if args.data else None
        stage = stage_from_state(Path(args.run) / "checkpoint.pt", objects, args.points)
        save_crop_stage(args.out, stage)
    except So3poseError as e:
        sys.exit(f"export_crop_stage.py: {e}")
    print(f"wrote {args.out}: {stage.candidate} crop network, objects {stage.obj_ids}, "
          f"{stage.n_points} points per crop")  # fmt: skip


if __name__ == "__main__":
    main()
