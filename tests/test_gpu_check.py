"""``benchmarks/gpu_check.py``: a failing or overlong stage is recorded, the others still run.

The whole ``--device cpu --quick`` run (~2 min) is a step of ``.ci/run``; here only what a
broken stage does.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import so3pose

REPO = Path(so3pose.__file__).resolve().parents[2]
SCRIPT = REPO / "benchmarks" / "gpu_check.py"
pytestmark = pytest.mark.skipif(not SCRIPT.is_file(), reason="no source checkout")


def _check(out: Path, *argv: str) -> tuple[int, dict]:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(SCRIPT), "--device", "cpu", "--quick", "--out", str(out), *argv]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    return res.returncode, json.loads((out / "summary.json").read_text())


def test_failed_and_timed_out_stages_are_recorded(tmp_path):
    rc, summary = _check(tmp_path / "a", "--stages", "eval_small", "eval_paper")
    assert rc == 1
    for stage in ("eval_small", "eval_paper"):  # no runs to evaluate: both fail, both recorded
        entry = summary["stages"][stage]
        assert entry["status"] == "failed" and "no checkpoint" in entry["error"]
    md = (tmp_path / "a" / "summary.md").read_text()
    assert "| eval_small | failed |" in md and "| eval_paper | failed |" in md

    rc, summary = _check(tmp_path / "b", "--stages", "render", "train_small",
                         "--budget-scale", "0.001")  # fmt: skip
    assert rc == 1
    assert [e["status"] for e in summary["stages"].values()] == ["timeout", "timeout"]
    assert summary["stages"]["train_small"]["partial"] == {"steps": 0}
