"""``so3pose demo``: render the demo objects, [train], evaluate with and without ICP."""

import argparse
import os
import time
from pathlib import Path

from so3pose.errors import So3poseError

HELP = "the embedded demo: render demo objects, evaluate the shipped (or a freshly trained) model"

DEFAULT_TEST_IMAGES = 200


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        default="so3pose_demo",
        metavar="DIR",
        help="working folder; renders and runs there are reused next time (default ./so3pose_demo)",
    )
    parser.add_argument(
        "--train-minutes",
        type=float,
        default=None,
        metavar="M",
        help="train the 'small' model from scratch for M minutes and evaluate it instead",
    )
    parser.add_argument(
        "--test-images",
        type=int,
        default=DEFAULT_TEST_IMAGES,
        metavar="N",
        help=f"test images to render and evaluate (default {DEFAULT_TEST_IMAGES})",
    )
    parser.add_argument(
        "--train-images",
        type=int,
        default=None,
        metavar="N",
        help="training images to render for --train-minutes (default 1500)",
    )
    parser.add_argument(
        "--checkpoint",
        default=None,
        metavar="PATH",
        help="evaluate this checkpoint or run folder instead of the shipped one",
    )
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="torch CPU threads (default: evaluation 1, for the same numbers on every run; "
        "training every core when the machine is idle, else 1: several threads on a busy "
        "machine run ~10x slower)",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="evaluation processes sharing the test frames (default: one per core; the "
        "numbers are the same for every count)",
    )
    parser.add_argument(
        "--overlays", type=int, default=4, metavar="N", help="overlay images of the first N frames"
    )


def _check(args: argparse.Namespace) -> None:
    if args.test_images < 1:
        raise So3poseError("--test-images must be a positive integer")
    if args.train_images is not None and args.train_images < 1:
        raise So3poseError("--train-images must be a positive integer")
    if args.train_minutes is not None and not args.train_minutes > 0:
        raise So3poseError("--train-minutes must be positive")
    if args.train_minutes is not None and args.checkpoint is not None:
        raise So3poseError("give either --train-minutes or --checkpoint, not both")
    if args.train_images is not None and args.train_minutes is None:
        raise So3poseError("--train-images needs --train-minutes")
    if args.threads is not None and args.threads < 1:
        raise So3poseError("--threads must be a positive integer")
    if args.jobs is not None and args.jobs < 1:
        raise So3poseError("--jobs must be a positive integer")
    if args.overlays < 0:
        raise So3poseError("--overlays must be >= 0")


def _model_to_evaluate(args: argparse.Namespace, data_dir: Path, out: Path) -> tuple[Path, str]:
    """(checkpoint or run folder, short name) to evaluate; trains first with --train-minutes."""
    from so3pose.engine import demo

    if args.train_minutes is not None:
        n_train = args.train_images or demo.DEFAULT_TRAIN_IMAGES
        spec = demo.SplitSpec("train", n_train, demo.TRAIN_SEED)
        print(f"rendering {n_train} training images into {data_dir / 'train'} (reused next time)")
        demo.ensure_split(data_dir, spec)
        name = f"small_{args.train_minutes:g}min"
        run_dir = out / "runs" / name
        from so3pose.blas import torch_threads
        from so3pose.cli import default_threads

        threads = args.threads or default_threads()
        print(f"training 'small' from scratch for {args.train_minutes:g} min in {run_dir} "
              f"({threads} torch thread{'s' if threads > 1 else ''})")  # fmt: skip
        with torch_threads(threads):  # evaluation's count, as run() set it, comes back after
            demo.train_demo_model(data_dir, run_dir, args.train_minutes, device=args.device)
        return run_dir, name
    if args.checkpoint is not None:
        path = Path(args.checkpoint)
        if not path.exists():
            raise So3poseError(f"--checkpoint: not found: {path}")
        return path, "checkpoint"
    return _shipped(), "shipped"


def _cores() -> int:
    """CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _shipped() -> Path:
    from so3pose.engine import demo

    shipped = demo.shipped_checkpoint()
    if shipped is None:
        raise So3poseError(
            "this install ships no demo checkpoint (so3pose/assets/demo_small.pt); "
            "train one with: so3pose demo --train-minutes 10"
        )
    return shipped


def run(args: argparse.Namespace) -> int:
    from so3pose import scoring
    from so3pose.data.objects import DEMO_NAMES
    from so3pose.engine import demo

    _check(args)
    import torch

    torch.set_num_threads(args.threads or 1)  # evaluation: one thread unless told otherwise
    t0 = time.perf_counter()
    out = Path(args.out)
    data_dir = out / "data"
    if args.train_minutes is None and args.checkpoint is None:
        _shipped()  # before rendering: one line when this install has no checkpoint
    test = demo.SplitSpec("test", args.test_images, demo.TEST_SEED)
    reused = demo.ensure_split(data_dir, test)
    what = "reusing" if reused else "rendered"
    print(f"{what} {args.test_images} test images in {data_dir / 'test'} "
          f"({test.height}x{test.width}, {test.objects_per_image[0]}-{test.objects_per_image[1]} "
          "objects each, with occlusion and sensor noise)")  # fmt: skip
    model, name = _model_to_evaluate(args, data_dir, out)
    eval_dir = out / "eval" / name
    jobs = args.jobs or _cores()
    print(f"evaluating {model} on the test split: network, + ICP, + model-based search "
          f"({jobs} process{'es' if jobs > 1 else ''})")  # fmt: skip
    reports = demo.evaluate_modes(model, data_dir, eval_dir, args.device, args.overlays,
                                  names=DEMO_NAMES, jobs=jobs)  # fmt: skip
    sym = scoring.symmetric_ids_of(data_dir)
    print()
    print(demo.format_demo_table(reports, sym, DEMO_NAMES))
    print()
    csv_name = f"so3pose_{data_dir.resolve().name}-test.csv"
    print(f"results CSV (BOP):  {eval_dir}/{{no_icp,icp,search}}/{csv_name}")
    print(f"accuracy plots:     {eval_dir}/{{no_icp,icp,search}}/accuracy.png")
    if args.overlays:
        print(f"overlays:           {eval_dir / 'no_icp' / 'overlays'}/ "
              "(ground truth left, network estimate right, object names below)")  # fmt: skip
    print(f"score reports:      {eval_dir}/{{no_icp,icp,search}}/report.json "
          f"(BOP19 MSSD/MSPD recalls too)")  # fmt: skip
    print(f"demo finished in {time.perf_counter() - t0:.0f} s")
    return 0
