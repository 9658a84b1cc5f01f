"""The ``so3pose`` package has no import cycle.

The graph is built statically from the ``import`` statements of every module under
``src/so3pose`` (parsed with :mod:`ast`, so imports inside functions and under ``TYPE_CHECKING``
count as well): a module ``a`` has an edge to ``b`` when ``a`` imports ``b`` or a name from it.
Relative imports are resolved against the importing module's package; ``from pkg import name``
is an edge to ``pkg.name`` when that is a module, else to ``pkg`` (its ``__init__``). Importing a
submodule ``pkg.sub`` also runs ``pkg/__init__``, which is one more edge to ``pkg`` unless the
importer lies inside ``pkg`` itself (then the package is already being imported).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "so3pose"


def module_names(src: Path, package: str) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file of ``package`` under ``src``."""
    names = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def _package_of(module: str, path: Path) -> str:
    """The package a module's relative imports are resolved against."""
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _resolve_relative(package: str, level: int, name: str | None) -> str:
    base = package.split(".")
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def imported_modules(module: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that ``module`` (file ``path``) imports, at any nesting depth."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    targets: set[str] = set()  # dotted names whose module (and enclosing packages) must run
    explicit: set[str] = set()  # packages whose own __init__ names are imported
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _resolve_relative(_package_of(module, path), node.level, node.module)
            else:
                base = node.module or ""
            targets.add(base)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in known:
                    targets.add(sub)
                elif base in known:
                    explicit.add(base)  # a name defined in (or re-exported by) base itself
    edges = {name for name in explicit if name != module}
    for target in targets:
        # the longest known prefix is the module that runs ("so3pose.geometry.rotations.x" ->
        # "so3pose.geometry.rotations"); every enclosing package's __init__ runs before it
        parts = target.split(".")
        for i in range(len(parts), 0, -1):
            name = ".".join(parts[:i])
            if name not in known:
                continue
            if name == module or module.startswith(name + "."):
                continue  # the importer's own package is already being imported
            edges.add(name)
    return edges


def import_graph(src: Path = SRC, package: str = PACKAGE) -> dict[str, set[str]]:
    """Module -> set of ``package`` modules it imports (statically, all nesting levels)."""
    names = module_names(src, package)
    known = set(names)
    return {m: imported_modules(m, p, known) for m, p in names.items()}


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """The components of two or more mutually importing modules (or one importing itself).

    Tarjan's algorithm, iterative; each component sorted, the list sorted.
    """
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    comp.append(member)
                    if member == node:
                        break
                if len(comp) > 1 or node in graph.get(node, ()):
                    components.append(sorted(comp))
    return sorted(components)


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One shortest cycle through the first module of each :func:`strongly_connected` component.

    Each cycle is a list of modules, each importing the next and the last importing the first.
    """
    return [_cycle_through(c[0], set(c), graph) for c in strongly_connected(graph)]


def _cycle_through(start: str, comp: set[str], graph: dict[str, set[str]]) -> list[str]:
    """A shortest path start -> ... -> start inside ``comp`` (breadth-first)."""
    parent: dict[str, str] = {}
    frontier = [start]
    seen = {start}
    while frontier:
        nxt = []
        for node in frontier:
            for child in sorted(graph[node] & comp):
                if child == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return path[::-1]
                if child not in seen:
                    seen.add(child)
                    parent[child] = node
                    nxt.append(child)
        frontier = nxt
    raise AssertionError(f"{start} is not on a cycle")  # pragma: no cover


def test_no_import_cycle_in_package() -> None:
    graph = import_graph()
    assert len(graph) > 30, "the package was not found"
    components = strongly_connected(graph)
    message = "\n".join(
        f"{' -> '.join([*cycle, cycle[0]])}   (modules in the loop: {', '.join(comp)})"
        for comp, cycle in zip(components, find_cycles(graph), strict=True)
    )
    assert not components, f"import cycles in {PACKAGE}:\n{message}"


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


@pytest.mark.parametrize(
    "files, expected",
    [
        # a module-level import one way, a function-level one back
        (
            {
                "p/__init__.py": "",
                "p/a.py": "from p import b\n",
                "p/b.py": "def f():\n    import p.a\n",
            },
            [["p.a", "p.b"]],
        ),
        # relative imports, two levels, `from .. import name`
        (
            {
                "p/__init__.py": "",
                "p/x/__init__.py": "",
                "p/x/a.py": "from ..y import b\n",
                "p/y/__init__.py": "",
                "p/y/b.py": "from .. import x\nfrom ..x.a import thing\n",
            },
            [["p.x.a", "p.y.b"]],
        ),
        # a package __init__ re-exporting a submodule that imports a sibling package
        (
            {
                "p/__init__.py": "",
                "p/x/__init__.py": "from .a import f\n",
                "p/x/a.py": "from p.y.b import g\n",
                "p/y/__init__.py": "",
                "p/y/b.py": "from p.x import f\n",
            },
            [["p.x", "p.x.a", "p.y.b"]],
        ),
        # no cycle: a submodule importing its own package's __init__ and a sibling
        (
            {
                "p/__init__.py": "from .a import f\n",
                "p/a.py": "from .b import g\n",
                "p/b.py": "import os\n",
            },
            [],
        ),
    ],
)
def test_find_cycles_on_small_packages(tmp_path: Path, files, expected) -> None:
    _write(tmp_path, files)
    cycles = find_cycles(import_graph(tmp_path, "p"))
    assert [sorted(c) for c in cycles] == expected
