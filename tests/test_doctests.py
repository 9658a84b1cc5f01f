"""The docstring examples of ``so3pose.geometry`` run, and give the output they show.

Every module of the package is collected (``pkgutil``), so a new module's examples run too. A
module's examples run in its own namespace (as ``python -m doctest`` would), with whitespace
normalised; ``# doctest: +SKIP`` examples are not counted as run.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil
import types

import pytest

import so3pose.geometry

GEOMETRY_MODULES = sorted(
    m.name for m in pkgutil.iter_modules(so3pose.geometry.__path__, "so3pose.geometry.")
)
WITH_EXAMPLES = {"camera", "checks", "fitting", "normals", "rotations", "transforms"}
"""Modules that must keep at least one executed example."""


def run_examples(module: types.ModuleType) -> tuple[int, int, str]:
    """Run the doctests of ``module``: (examples run, examples failed, the failure report)."""
    finder = doctest.DocTestFinder(exclude_empty=True)
    report: list[str] = []
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE, verbose=False)
    for test in finder.find(module, module.__name__, globs=vars(module).copy()):
        runner.run(test, out=report.append)
    result = runner.summarize(verbose=False)
    return result.attempted, result.failed, "".join(report)


@pytest.mark.parametrize("name", GEOMETRY_MODULES)
def test_geometry_examples_hold(name: str) -> None:
    attempted, failed, report = run_examples(importlib.import_module(name))
    assert failed == 0, f"{failed} of {attempted} examples of {name} failed:\n{report}"
    if name.rpartition(".")[2] in WITH_EXAMPLES:
        assert attempted > 0, f"{name} has no executed example"


def test_geometry_has_real_examples() -> None:
    total = sum(run_examples(importlib.import_module(n))[0] for n in GEOMETRY_MODULES)
    assert total >= 30  # 38 when this was written


def test_a_wrong_example_fails() -> None:
    module = types.ModuleType("fake_geometry")
    exec(
        'def double(x):\n    """Twice x.\n\n    >>> double(2)\n    5\n    >>> double(1)\n'
        '    2\n    """\n    return 2 * x\n',
        module.__dict__,
    )
    attempted, failed, report = run_examples(module)
    assert (attempted, failed) == (2, 1)
    assert "Expected:\n    5\nGot:\n    4" in report
