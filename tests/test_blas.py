"""so3pose.blas: numpy's BLAS on one thread inside the block, restored after, torch untouched."""

import os
import subprocess
import sys

import pytest
import torch

threadpoolctl = pytest.importorskip("threadpoolctl")

from so3pose.blas import one_blas_thread  # noqa: E402


def blas_threads() -> list[int]:
    return [d["num_threads"] for d in threadpoolctl.threadpool_info() if d["user_api"] == "blas"]


def test_one_blas_thread_limits_blas_only_and_restores():
    with one_blas_thread():  # loads the BLAS libraries of numpy, SciPy and OpenCV
        pass
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        before, torch_before = blas_threads(), torch.get_num_threads()
        assert before and max(before) == 2
        with one_blas_thread():
            assert blas_threads() == [1] * len(before)
            assert torch.get_num_threads() == torch_before
        assert blas_threads() == before


def test_cli_sets_one_openblas_thread_unless_the_user_chose():
    code = "import os, so3pose.cli; print(os.environ['OPENBLAS_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "1", out.stderr
    env["OPENBLAS_NUM_THREADS"] = "3"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "3", out.stderr
