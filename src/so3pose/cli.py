"""The ``so3pose`` command line: parses arguments and dispatches to ``so3pose.commands.*``.

Each command lives in its own module ``so3pose.commands.<name>`` exposing ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. User errors (:class:`So3poseError`) are printed
as one line on stderr with exit code 2.
"""

import argparse
import importlib
import os
import sys


def default_wait_policy(load: float | None = None, cores: int | None = None) -> str:
    """OpenMP wait policy for this run: spin (ACTIVE) on an idle machine, sleep when it is busy.

    Spinning workers made the ``small`` network 1.5x faster on idle cores (75 vs 113 ms at 2
    threads) but 3-30x slower whenever another process held a core (docs/performance.md), so
    PASSIVE is chosen once the 1-minute load average reaches half the cores.
    """
    try:
        load = os.getloadavg()[0] if load is None else load
    except OSError:
        return "PASSIVE"
    cores = cores or os.cpu_count() or 1
    return "ACTIVE" if load < 0.5 * cores else "PASSIVE"


# Set before any command imports torch; an explicit OMP_WAIT_POLICY of the user wins.
os.environ.setdefault("OMP_WAIT_POLICY", default_wait_policy())

from so3pose.errors import So3poseError  # noqa: E402  (after the OpenMP setting)

COMMANDS = ("demo", "synth", "train", "predict", "evaluate", "score", "export", "bench")


def _load(name: str):
    try:
        return importlib.import_module(f"so3pose.commands.{name}")
    except ModuleNotFoundError as e:
        if e.name == f"so3pose.commands.{name}":
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with one sub-parser per available command."""
    parser = argparse.ArgumentParser(
        prog="so3pose", description="6D object pose estimation with SO(3)-equivariant features."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = _load(name)
        if module is None:
            sub.add_parser(name, help="(not yet available)")
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``so3pose`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    module = _load(args.command)
    if module is None:
        print(f"so3pose {args.command}: not yet available in this version", file=sys.stderr)
        return 1
    try:
        return int(module.run(args) or 0)
    except So3poseError as e:
        print(f"so3pose {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"so3pose {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
