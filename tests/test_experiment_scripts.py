"""The scripts of ``benchmarks/experiments/`` take their settings as command-line options.

Each script imports without running anything (its work sits behind ``main()``), answers
``--help`` with exit code 0 and a usage line, and reads no environment variable.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "benchmarks" / "experiments"
SCRIPTS = sorted(EXPERIMENTS.glob("*.py")) if EXPERIMENTS.is_dir() else []


def environment_reads(tree: ast.AST) -> list[int]:
    """Line numbers of ``os.environ`` / ``os.getenv`` / ``environ`` / ``getenv`` uses."""
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in ("environ", "getenv"):
            lines.append(node.lineno)
        elif isinstance(node, ast.Name) and node.id in ("environ", "getenv"):
            lines.append(node.lineno)
        elif isinstance(node, ast.ImportFrom) and node.module == "os":
            lines += [node.lineno for a in node.names if a.name in ("environ", "getenv")]
    return sorted(set(lines))


@pytest.mark.skipif(not SCRIPTS, reason="benchmarks/experiments not in this checkout")
@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_has_options_not_environment_variables(script: Path, monkeypatch, capsys):
    tree = ast.parse(script.read_text(encoding="utf-8"), filename=str(script))
    assert not environment_reads(tree), f"{script.name} reads the environment"
    spec = importlib.util.spec_from_file_location(f"experiment_{script.stem}", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # must not start the experiment
    assert callable(getattr(module, "main", None)), f"{script.name} has no main()"
    monkeypatch.setattr(sys, "argv", [script.name, "--help"])
    with pytest.raises(SystemExit) as exit_info:
        module.main()
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith("usage:")


def test_environment_reads_are_found():
    code = "import os\nfrom os import getenv\nx = os.environ.get('A')\ny = getenv('B')\n"
    assert environment_reads(ast.parse(code)) == [2, 3, 4]


@pytest.mark.skipif(not (EXPERIMENTS / "unseen_surfaces.py").is_file(), reason="not in checkout")
def test_unseen_surfaces_table_bins_like_a_brute_force_count():
    import numpy as np

    spec = importlib.util.spec_from_file_location("unseen", EXPERIMENTS / "unseen_surfaces.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rng = np.random.default_rng(0)
    rows = [{"obj_id": int(o), "add_err_d": float(e), "down_share": float(d), "rot_err_deg": 0.0}
            for o, e, d in zip(rng.integers(1, 4, 300), rng.uniform(0, 0.2, 300),
                               rng.uniform(0, 0.6, 300), strict=True)]  # fmt: skip
    rows.append({"obj_id": 9, "add_err_d": 0.05, "down_share": 0.0, "rot_err_deg": 0.0})
    lines = module.table(rows, [0.05, 0.2]).splitlines()
    assert lines[0].count("|") == 6 and len(lines) == 2 + 4
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        o = int(cells[0])
        mine = [r for r in rows if r["obj_id"] == o]
        for cell, (lo, hi) in zip(
            cells[1:], [(0, 2), (0, 0.05), (0.05, 0.2), (0.2, 2)], strict=True
        ):
            sel = [r for r in mine if lo <= r["down_share"] < hi]
            if not sel:
                assert cell == "- (0)"
                continue
            hit = 100 * sum(r["add_err_d"] < 0.1 for r in sel) / len(sel)
            assert cell == f"{hit:.1f} ({len(sel)})"
