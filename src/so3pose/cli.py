"""The ``so3pose`` command line: parses arguments and dispatches to ``so3pose.commands.*``.

Each command lives in its own module ``so3pose.commands.<name>`` exposing ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. User errors (:class:`So3poseError`) are printed
as one line on stderr with exit code 2.
"""

import argparse
import importlib
import os
import sys
import time


def default_wait_policy(
    load: float | None = None, cores: int | None = None, command: str | None = None
) -> str:
    """OpenMP wait policy for this run: spin (ACTIVE) on an idle machine, sleep when it is busy.

    Spinning workers made the ``small`` network 1.5x faster on idle cores (75 vs 113 ms at 2
    threads) but 3-30x slower whenever another process held a core (docs/performance.md), so
    PASSIVE is chosen once the 1-minute load average reaches half the cores. ``train`` always
    sleeps: spinning did not make training faster on the idle 2-core machine (0.33 against
    0.32-0.37 steps/s), and a run of hours that spins makes everything started beside it, and
    itself, several times slower.
    """
    if command == "train":
        return "PASSIVE"
    try:
        load = os.getloadavg()[0] if load is None else load
    except OSError:
        return "PASSIVE"
    cores = cores or os.cpu_count() or 1
    return "ACTIVE" if load < 0.5 * cores else "PASSIVE"


def busy_cores(window: float = 0.5) -> float | None:
    """Cores busy right now (Linux ``/proc/stat`` over ``window`` seconds; None elsewhere).

    Unlike the load average (a one-minute mean) it does not remember what this process itself
    just did, e.g. render the training split on every core."""

    def sample() -> tuple[int, int]:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
        return v[3] + v[4], sum(v)  # idle + iowait, total

    try:
        idle0, total0 = sample()
        time.sleep(window)
        idle1, total1 = sample()
    except (OSError, ValueError, IndexError):
        return None
    cores = os.cpu_count() or 1
    return cores * (1.0 - (idle1 - idle0) / max(total1 - total0, 1))


def default_threads(load: float | None = None, cores: int | None = None) -> int:
    """torch CPU threads for training: every core on an idle machine, one when it is busy.

    ``load``: busy cores (default :func:`busy_cores`, else the 1-minute load average); idle
    means below half the cores, the rule of :func:`default_wait_policy`. On the idle 2-core
    machine 2 threads trained ``small`` 1.6x faster than one (1.57 against 2.57 s per step);
    with another process on a core, 2 threads ran the network 10x slower (docs/experiments.md).
    """
    cores = cores or os.cpu_count() or 1
    if load is None:
        load = busy_cores()  # None: default_wait_policy falls back to the load average
    return cores if default_wait_policy(load, cores) == "ACTIVE" else 1


# Set before any command imports torch or numpy; a value the user set wins.
os.environ.setdefault(
    "OMP_WAIT_POLICY", default_wait_policy(command=sys.argv[1] if len(sys.argv) > 1 else None)
)
# numpy's OpenBLAS threads spin after each call and take the cores from torch's (so3pose.blas).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from so3pose.errors import So3poseError  # noqa: E402  (after the OpenMP setting)
from so3pose.malloc import keep_freed_memory  # noqa: E402

# Freed tensor memory stays in the process: no page faults on every allocation (so3pose.malloc).
keep_freed_memory()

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
    except OSError as e:  # a path that cannot be read or written: name it, no traceback
        where = f": {e.filename}" if e.filename is not None else ""
        print(f"so3pose {args.command}: error: {e.strerror or e}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"so3pose {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
