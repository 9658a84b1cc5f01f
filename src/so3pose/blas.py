"""numpy / SciPy / OpenCV BLAS kept on one thread while torch runs on the cores.

The OpenBLAS builds that numpy, SciPy and OpenCV ship start one worker thread per core and let
them spin for a while after every threaded call. Between the frame's numpy work (back-projection,
the plane fit, normals, stage 2's crops) and the network, those spinning threads took the cores
from torch's own threads: on the 2-core benchmark machine the frame ran 1.5-2x slower end to end
than its stages one by one (docs/performance.md). The numpy work of a frame is small, so one BLAS
thread costs it nothing measurable.

The command line sets ``OPENBLAS_NUM_THREADS=1`` before numpy is imported (a value of the user's
wins); :meth:`so3pose.Estimator.predict` and the frames of :mod:`so3pose.engine.evaluate` limit
the loaded BLAS libraries with :func:`one_blas_thread` (``threadpoolctl``), so that library users
get the same.
"""

import contextlib
from collections.abc import Iterator

__all__ = ["one_blas_thread", "torch_threads"]

_controller = None


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Within the block, every BLAS library loaded so far runs on one thread (torch untouched).

    The libraries are looked up once (about 2 ms), each entry after that costs ~35 us.
    """
    global _controller
    if _controller is None:
        import cv2  # noqa: F401  (load the BLAS libraries the pipeline uses before the lookup)
        import numpy  # noqa: F401
        import scipy.spatial  # noqa: F401
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    with _controller.limit(limits=1, user_api="blas"):
        yield


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Within the block torch runs its CPU operators on ``n`` threads; the caller's count comes
    back after, also when the block raises (nothing is changed when it is ``n`` already)."""
    import torch

    kept = torch.get_num_threads()
    if kept != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if kept != n:
            torch.set_num_threads(kept)
