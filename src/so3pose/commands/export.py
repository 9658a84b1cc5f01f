"""``so3pose export``: a trained run's network as an ONNX file (voting and fitting not included).

A run with a stage 2 (``RUN/stage2.pt`` or ``<name>.stage2.pt``) also gets its crop network,
``<out stem>.stage2.onnx`` beside ``--out`` (a further network ``--part NAME`` gets
``<out stem>.stage2.NAME.onnx``); ``--backend onnx --onnx <out>`` runs them all.
"""

import argparse
from pathlib import Path

from so3pose.commands._extras import require_onnx
from so3pose.errors import So3poseError

HELP = "export a run's network to ONNX (for the ONNX Runtime backend: --backend onnx)"


def parse_size(text: str | None) -> tuple[int, int] | None:
    """``"240x320"`` (H x W) -> (240, 320); None stays None."""
    if text is None:
        return None
    parts = text.lower().replace(",", "x").split("x")
    try:
        h, w = (int(p) for p in parts)
    except ValueError:
        raise So3poseError(f"--image-size {text!r}: expected HxW, e.g. 240x320") from None
    if h < 8 or w < 8:
        raise So3poseError(f"--image-size {text!r}: both sides must be at least 8 pixels")
    return h, w


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="run folder (or a checkpoint file)")
    parser.add_argument("--format", default="onnx", choices=("onnx",), help="export format")
    parser.add_argument("--out", required=True, metavar="model.onnx", help="output file")
    parser.add_argument(
        "--image-size",
        default=None,
        metavar="HxW",
        help="network RGB input size = camera image size x the run's image_scale "
        "(default: the model config's image_size); fixed in the exported graph",
    )
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    parser.add_argument(
        "--no-stage2",
        dest="stage2",
        action="store_false",
        help="leave out the stage-2 crop network (written by default, when the run has one, "
        "as <out stem>.stage2.onnx)",
    )


def run(args: argparse.Namespace) -> int:
    from so3pose.export import export_run, read_metadata

    size = parse_size(args.image_size)
    out = Path(args.out)
    if out.suffix.lower() != ".onnx":
        raise So3poseError(f"--out {out}: expected a .onnx file name")
    require_onnx("so3pose export", ("onnx",))
    written = export_run(args.run, out, image_size=size, opset=args.opset, stage2=args.stage2)
    meta = read_metadata(out)
    h, w = meta["image_size"]
    print(
        f"exported {meta['model_name']} network ({h}x{w} RGB input, dynamic batch and points, "
        f"objects {meta.get('obj_ids')}) to {out} ({out.stat().st_size / 1e6:.1f} MB)"
    )
    for crop in written[1:]:
        meta = read_metadata(crop)
        print(
            f"exported the stage-2 {meta['candidate']} crop network {meta.get('part', 'main')!r} "
            f"(objects {meta.get('obj_ids')}, dynamic crops and points) to {crop} "
            f"({crop.stat().st_size / 1e6:.1f} MB)"
        )
    return 0
