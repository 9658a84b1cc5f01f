"""``so3pose synth``: render a BOP-format RGB-D dataset of the demo objects or a models folder."""

import argparse
import re

from so3pose.errors import So3poseError

HELP = "render a synthetic BOP dataset (models, RGB-D, masks, GT) from meshes"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--objects",
        default="demo",
        metavar="demo|MODELS_DIR",
        help="'demo' (procedural objects) or a BOP models folder",
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="dataset folder to write (the same command again resumes a stopped run; one "
        "synth at a time writes a split)",
    )
    parser.add_argument("--split", default="train", help="split name, e.g. train or test")
    parser.add_argument("--images", default="10", metavar="N", help="number of images")
    parser.add_argument("--size", default="480x640", metavar="HxW", help="image size")
    parser.add_argument(
        "--objects-per-image",
        default="3-5",
        metavar="A-B",
        help="GT objects per image, drawn uniformly in [A, B]",
    )
    parser.add_argument(
        "--obj-ids",
        default=None,
        metavar="IDS",
        help="comma-separated object ids to use (default: all)",
    )
    parser.add_argument("--seed", default="0", metavar="S", help="random seed")
    parser.add_argument(
        "--rotations",
        default="uniform",
        metavar="uniform|upper",
        help="object rotations: uniform on SO(3), or upright seen from above",
    )
    parser.add_argument(
        "--background",
        default="plane",
        metavar="plane|image",
        help="textured ground plane (with depth) or a background image only",
    )
    parser.add_argument(
        "--distractors",
        default=None,
        metavar="DIR",
        help="BOP models folder of clutter objects (not in the ground truth)",
    )
    parser.add_argument(
        "--distractors-per-image",
        default="0-3",
        metavar="A-B",
        help="clutter objects per image (with --distractors), drawn uniformly in [A, B]",
    )
    parser.add_argument(
        "--occluders",
        default="0-0",
        metavar="A-B",
        help="more clutter objects per image (with --distractors), each set in front of a "
        "ground-truth object so that it hides part of it",
    )
    parser.add_argument(
        "--noise",
        action="store_true",
        help="sensor-like depth noise and holes, colour jitter and blur",
    )
    parser.add_argument(
        "--sensor",
        default="structured-light",
        metavar="gaussian|structured-light",
        help="depth model of --noise: a structured-light sensor (projector shadows, edge "
        "losses, correlated noise, 1 mm steps; the default) or independent noise and holes",
    )
    parser.add_argument(
        "--appearance",
        default="basic",
        metavar="basic|photo",
        help="look of the RGB: one light and a procedural background, or photo: a room with "
        "textured table, floor and walls, 2-3 coloured lights with shadows and highlights, "
        "textured clutter, camera exposure, white balance, blur and noise (depth unchanged)",
    )
    parser.add_argument(
        "--placement",
        default="cluster",
        metavar="cluster|desk",
        help="objects set apart in a cluster, or desk: touching one another and some stacked "
        "(all --distractors models in use)",
    )
    parser.add_argument(
        "--camera",
        default=None,
        metavar="FILE",
        help="BOP camera.json (fx, fy, cx, cy at the --size) of the camera to render with "
        "(default: the LineMOD camera scaled to --size)",
    )
    parser.add_argument(
        "--elevation",
        default="20-80",
        metavar="A-B",
        help="camera elevation above the table in degrees, drawn uniformly in [A, B] "
        "(20-45: a camera looking across a desk, the room behind)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _int(text: str, name: str, minimum: int = 0) -> int:
    if not re.fullmatch(r"\d+", text.strip()) or int(text) < minimum:
        raise So3poseError(f"{name} {text!r}: expected an integer >= {minimum}")
    return int(text)


def _pair(text: str, sep: str, name: str, form: str) -> tuple[int, int]:
    m = re.fullmatch(rf"\s*(\d+)\s*{sep}\s*(\d+)\s*", text)
    if not m:
        raise So3poseError(f"{name} {text!r}: expected {form}")
    return int(m.group(1)), int(m.group(2))


def _camera(path: str) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` of a BOP camera.json; one-line errors naming the file."""
    import json
    from pathlib import Path

    try:
        doc = json.loads(Path(path).read_text())
        values = tuple(float(doc[k]) for k in ("fx", "fy", "cx", "cy"))
    except FileNotFoundError:
        raise So3poseError(f"--camera {path}: file not found") from None
    except (OSError, ValueError, TypeError) as e:
        raise So3poseError(f"--camera {path}: not a readable JSON camera ({e})") from None
    except KeyError as e:
        raise So3poseError(f"--camera {path}: missing key {e} (needs fx, fy, cx, cy)") from None
    return values[0], values[1], values[2], values[3]


def run(args: argparse.Namespace) -> int:
    from so3pose.data.synth import SynthConfig, synthesize

    h, w = _pair(args.size, "[xX]", "--size", "HxW, e.g. 480x640")
    a, b = _pair(args.objects_per_image, "-", "--objects-per-image", "A-B, e.g. 3-5")
    if args.background not in ("plane", "image"):
        raise So3poseError(f"--background {args.background!r}: expected plane or image")
    da, db = _pair(args.distractors_per_image, "-", "--distractors-per-image", "A-B, e.g. 0-3")
    oa, ob = _pair(args.occluders, "-", "--occluders", "A-B, e.g. 1-2")
    for name, (lo, hi) in [
        ("--objects-per-image", (a, b)),
        ("--distractors-per-image", (da, db)),
        ("--occluders", (oa, ob)),
    ]:
        if lo > hi:
            raise So3poseError(f"{name} {lo}-{hi}: A must not exceed B")  # fmt: skip
    obj_ids = None
    if args.obj_ids:
        try:
            obj_ids = [int(x) for x in args.obj_ids.split(",") if x.strip()]
        except ValueError:
            raise So3poseError(f"--obj-ids {args.obj_ids!r}: expected e.g. 1,5,6") from None
    camera = None if args.camera is None else _camera(args.camera)
    cfg = SynthConfig(
        split=args.split,
        n_images=_int(args.images, "--images", 1),
        height=h,
        width=w,
        objects_per_image=(a, b),
        seed=_int(args.seed, "--seed"),
        rotations=args.rotations,
        noise=bool(args.noise),
        background=args.background,
        n_distractors=(da, db),
        occluders=(oa, ob),
        sensor=args.sensor,
        camera=camera,
        appearance=args.appearance,
        placement=args.placement,
        elevation=_pair(args.elevation, "-", "--elevation", "A-B degrees, e.g. 20-45"),
    )
    if not re.fullmatch(r"[A-Za-z0-9_\-]+", args.split):
        raise So3poseError(f"--split {args.split!r}: use letters, digits, '_' or '-'")
    out = synthesize(
        args.objects,
        args.out,
        cfg,
        obj_ids=obj_ids,
        distractors=args.distractors,
        progress=not args.quiet,
    )
    print(f"wrote {cfg.n_images} images to {out / cfg.split}")
    return 0
