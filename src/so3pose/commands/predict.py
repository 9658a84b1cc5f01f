"""``so3pose predict``: 6D poses for one RGB-D frame, from a run folder alone."""

import argparse

from so3pose.commands._common import add_runtime_arguments
from so3pose.config import PredictConfig
from so3pose.engine.predict import parse_K

HELP = "poses for one RGB-D frame (RGB + depth + K) -> JSON [+ overlay PNG]"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="run folder (or a checkpoint file)")
    parser.add_argument("--rgb", required=True, metavar="FILE", help="8-bit colour image")
    parser.add_argument(
        "--depth",
        required=True,
        metavar="FILE",
        help="depth image (16-bit PNG of raw units, or .npy)",
    )
    parser.add_argument("--K", required=True, metavar="fx,fy,cx,cy", help="intrinsics, pixels")
    parser.add_argument(
        "--depth-scale",
        type=float,
        default=1.0,
        metavar="S",
        help="millimetres per raw depth unit, as BOP depth_scale: metres = "
        "raw*S/1000 (1 for mm PNGs, 0.1 for YCB-Video, 1000 for .npy in metres)",
    )
    parser.add_argument("--icp", action="store_true", help="refine poses with ICP")
    parser.add_argument(
        "--search",
        action="store_true",
        help="model-based pose search after the network: ICP from 1024 rotations about the "
        "estimated centre, scored on the depth image (so3pose.geometry.pose_search)",
    )
    parser.add_argument("--out", required=True, metavar="poses.json")
    parser.add_argument(
        "--overlay", default=None, metavar="out.png", help="also write an overlay image"
    )
    add_runtime_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from so3pose.engine.predict import predict

    K = parse_K(args.K)
    cfg = PredictConfig(
        run=args.run,
        rgb=args.rgb,
        depth=args.depth,
        K=(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])),
        out=args.out,
        depth_scale=args.depth_scale,
        icp=args.icp,
        search=args.search,
        overlay=args.overlay,
        device=args.device,
        backend=args.backend,
        onnx=args.onnx,
        points=args.points,
        drop_plane=args.drop_plane,
    )
    poses = predict(cfg)
    print(f"{len(poses)} pose(s) written to {cfg.out}")
    for obj_id, _R, t, score in poses:
        print(f"  obj {obj_id:3d}  t = [{t[0]:+.3f} {t[1]:+.3f} {t[2]:+.3f}] m  score {score:.3f}")
    return 0
