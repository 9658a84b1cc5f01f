"""``so3pose bench`` and the ONNX commands after the main install (no onnx, onnxruntime,
scikit-learn): the torch rows run, the rest is one line naming the install command.

The packages are hidden by modules of the same names first on ``PYTHONPATH`` that raise the
``ModuleNotFoundError`` of a missing package; the benchmark's child processes inherit it.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

import so3pose

SRC = Path(so3pose.__file__).resolve().parents[1]
REPO = SRC.parent
HIDDEN = ("onnx", "onnxruntime", "sklearn")


@pytest.fixture
def main_install_env(tmp_path) -> dict[str, str]:
    """Environment in which onnx, onnxruntime and sklearn cannot be imported."""
    shim = tmp_path / "hide"
    shim.mkdir()
    for name in HIDDEN:
        (shim / f"{name}.py").write_text(
            f"raise ModuleNotFoundError(\"No module named '{name}'\", name={name!r})\n"
        )
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(shim), str(SRC), env.get("PYTHONPATH", "")])
    check = subprocess.run([sys.executable, "-c", "import onnx"], env=env, capture_output=True)
    assert check.returncode != 0  # the shim works
    return env


def _so3pose(env, *argv, timeout=600) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "so3pose.cli", *argv]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.skipif(not (REPO / "benchmarks" / "run.py").is_file(), reason="no source checkout")
def test_bench_quick_runs_without_onnx(main_install_env):
    res = _so3pose(main_install_env, "bench", "--quick", "--models", "small", "--repeats", "1",
                   "--skip", "train", "ratios")  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert "network, torch eager" in res.stdout and "ONNX Runtime," not in res.stdout
    notes = [line for line in res.stdout.splitlines() if "not run" in line and "onnx" in line]
    assert len(notes) == 1 and 'pip install -e ".[export]"' in notes[0]
    res = _so3pose(main_install_env, "bench", "--quick", "--backends", "onnx")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "[export]" in res.stderr


def test_onnx_commands_are_one_line_without_onnx(main_install_env, tmp_path):
    from so3pose.engine.demo import shipped_checkpoint

    ckpt = shipped_checkpoint()
    if ckpt is None:
        pytest.skip("no shipped checkpoint")
    cases = [
        ["export", "--run", str(ckpt), "--out", str(tmp_path / "m.onnx")],
        ["predict", "--run", str(ckpt), "--rgb", "c.png", "--depth", "d.png", "--K", "1,1,1,1",
         "--out", str(tmp_path / "p.json"), "--backend", "onnx"],
        ["evaluate", "--run", str(ckpt), "--dataset", str(tmp_path), "--out",
         str(tmp_path / "ev"), "--backend", "onnx"],
    ]  # fmt: skip
    for argv in cases:
        res = _so3pose(main_install_env, *argv, timeout=120)
        err = res.stderr.strip()
        assert res.returncode == 2 and len(err.splitlines()) == 1, (argv[0], err[-2000:])
        assert "onnx" in err and "[export]" in err
    assert list(tmp_path.iterdir()) == [tmp_path / "hide"]  # nothing written
