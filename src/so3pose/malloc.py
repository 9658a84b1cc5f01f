"""glibc's malloc told to keep freed tensor memory in the process rather than hand it back.

A frame (or a training step) allocates and frees the same few-megabyte tensors again and again:
the VN edge tensors, the 2D encoder's maps, their gradients. glibc serves blocks above its mmap
threshold with a fresh ``mmap`` and returns them with ``munmap`` on free, and gives the top of
its heap back to the kernel once more than its trim threshold lies free there; either way the
next allocation starts on new pages, and the kernel zeroes every page on its first touch. With
the default (dynamic) thresholds, a frame of the shipped pair took about 7 000 such page faults
and a training step of ``small`` (batch 4) over 400 000. :func:`keep_freed_memory`
raises the mmap threshold to glibc's largest (32 MiB) and the trim threshold to 1 GiB: blocks up
to 32 MiB are then reused from the heap, and the freed memory stays in the process (the peak
resident memory does not grow; it is not handed back until the process ends). On the 2-core
benchmark machine a frame of ``so3pose predict`` ran 1.3x faster and a training step 1.45x
(docs/performance.md).

The command line calls it once at start (every command); library users may call it
themselves. It does nothing off glibc (macOS, Windows, musl), and nothing when the user set
``MALLOC_MMAP_THRESHOLD_`` or ``MALLOC_TRIM_THRESHOLD_`` (their values win), or runs under another
allocator (jemalloc or tcmalloc preloaded: glibc's settings then concern nobody).
"""

import ctypes
import os
import sys

__all__ = ["MMAP_THRESHOLD", "TRIM_THRESHOLD", "keep_freed_memory"]

MMAP_THRESHOLD = 32 << 20
"""Bytes: blocks up to this size come from the heap (glibc's largest mmap threshold, 64-bit)."""
TRIM_THRESHOLD = 1 << 30
"""Bytes of free memory at the top of the heap kept before glibc trims it."""
_M_TRIM_THRESHOLD = -1  # mallopt parameters of glibc's malloc.h
_M_MMAP_THRESHOLD = -3
_USER_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (:data:`MMAP_THRESHOLD`, :data:`TRIM_THRESHOLD`)
    for the rest of the process, once.

    Returns:
        True when glibc took both settings (now or at an earlier call); False where this is not
        glibc, or where the user set one of its ``MALLOC_*_THRESHOLD_`` variables.
    """
    global _applied
    if _applied is None:
        _applied = _set_thresholds()
    return _applied


def _set_thresholds() -> bool:
    if not sys.platform.startswith("linux") or any(v in os.environ for v in _USER_VARIABLES):
        return False
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018  (only glibc has it; musl's mallopt does nothing)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    )
