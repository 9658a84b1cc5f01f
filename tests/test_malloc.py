"""so3pose.malloc: freed memory kept in the process, counted in page faults (fresh processes)."""

import os
import platform
import subprocess
import sys

import pytest

from so3pose import malloc

glibc = pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
    reason="glibc's malloc only",
)

# Four 9 MiB arrays alive at once, written and freed, ten times: the page faults of the last five.
# Under glibc's dynamic thresholds (the first free of a mapped block raises the mmap threshold
# to its size and the trim threshold to twice that) part of the freed memory goes back to the
# kernel every round, and the next round faults on those pages again (as a frame's tensors did):
# about 10 000 of the 46 080 pages written here.
_ROUNDS = """
import resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from so3pose.malloc import keep_freed_memory
    print(keep_freed_memory())
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for i in range(10):
    if i == 5:
        start = faults()
    arrays = [np.ones(9 << 17) for _ in range(4)]  # 9 MiB of float64 each, every page written
    del arrays
print(faults() - start)
"""


def _faults(mode: str) -> tuple[list[str], int]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", _ROUNDS, mode], env=env, check=True,
                         capture_output=True, text=True).stdout.split()  # fmt: skip
    return out[:-1], int(out[-1])


@glibc
def test_keep_freed_memory_stops_the_page_faults_of_reallocation():
    _, default = _faults("default")
    said, kept = _faults("keep")
    assert said == ["True"]
    pages = 5 * 4 * (9 << 20) // 4096  # what the five rounds write
    assert default > pages // 10  # the default hands memory back: fresh pages each round
    assert kept < pages // 100


@glibc
def test_a_users_malloc_variable_wins(monkeypatch):
    monkeypatch.setattr(malloc, "_applied", None)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert malloc.keep_freed_memory() is False
    monkeypatch.setattr(malloc, "_applied", None)  # the real setting is left to the CLI


def test_off_linux_it_does_nothing(monkeypatch):
    monkeypatch.setattr(malloc, "_applied", None)
    monkeypatch.setattr(sys, "platform", "darwin")
    assert malloc.keep_freed_memory() is False
    assert malloc.keep_freed_memory() is False  # decided once
    monkeypatch.setattr(malloc, "_applied", None)
