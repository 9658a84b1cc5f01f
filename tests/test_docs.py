"""The user documentation (README.md, docs/) stays short, in the project's voice, and linked.

- README.md has at most 180 lines;
- README.md, docs/ and benchmarks/ never say "session" (ONNX Runtime sessions aside: an
  ``InferenceSession``, "ONNX Runtime session");
- README.md and docs/ name no absolute machine paths (``/work/``, ``/tmp/``, ``/root/``,
  ``/home/``); commands use paths relative to the repository or placeholders;
- every relative Markdown link in README.md and docs/ points to an existing file, and a
  ``#fragment`` to a heading of that file (GitHub's anchor rules).
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MAX_README_LINES = 180

SESSION = re.compile(r"\bsessions?\b", re.IGNORECASE)
ONNX_SESSION = re.compile(
    r"InferenceSession|SessionOptions|ONNX[ -]?Runtime (inference )?sessions?", re.IGNORECASE
)
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(work|tmp|root|home)/")
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~)")


def _user_docs() -> list[Path]:
    return [README, *sorted(DOCS.rglob("*.md"))]


def _text_files(folder: Path) -> list[Path]:
    suffixes = {".md", ".py", ".sh", ".txt", ".json", ".toml", ".cfg", ".yaml", ".yml", ".rst"}
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix in suffixes)


def session_lines(path: Path) -> list[str]:
    """``file:line: text`` of every line that says "session(s)" other than an ONNX session."""
    out = []
    for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if SESSION.search(ONNX_SESSION.sub("", line)):
            out.append(f"{path.relative_to(ROOT)}:{no}: {line.strip()}")
    return out


def machine_path_lines(path: Path) -> list[str]:
    """``file:line: text`` of every line naming an absolute machine path."""
    return [
        f"{path.relative_to(ROOT)}:{no}: {line.strip()}"
        for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if MACHINE_PATH.search(line)
    ]


def _prose(text: str) -> str:
    """The text without fenced code blocks and inline code spans (links there are not links)."""
    kept, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            kept.append(re.sub(r"`[^`]*`", "", line))
    return "\n".join(kept)


def heading_anchors(path: Path) -> set[str]:
    """GitHub's anchors of a Markdown file's headings: lower case, punctuation dropped, spaces
    to hyphens, the text of inline code kept, ``-1``, ``-2``... for repeats."""
    anchors: set[str] = set()
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        m = None if fenced else re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-")
            base, n = slug, 1
            while slug in anchors:
                slug, n = f"{base}-{n}", n + 1
            anchors.add(slug)
    return anchors


def broken_links(path: Path) -> list[str]:
    """``file: target (why)`` of every relative link that points nowhere."""
    out = []
    for target in LINK.findall(_prose(path.read_text(encoding="utf-8"))):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):
            continue  # http:, https:, mailto: ...
        file_part, _, fragment = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = f"{path.relative_to(ROOT)}: {target}"
        if not dest.exists():
            out.append(f"{where} (no such file)")
        elif fragment and dest.suffix == ".md" and fragment not in heading_anchors(dest):
            out.append(f"{where} (no heading #{fragment})")
    return out


def test_readme_is_at_most_180_lines():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES})"


def test_no_session_in_readme_docs_and_benchmarks():
    files = _user_docs() + _text_files(ROOT / "benchmarks")
    found = [line for f in files for line in session_lines(f)]
    assert not found, "say what was done, not when:\n" + "\n".join(found)


def test_no_machine_paths_in_readme_and_docs():
    found = [line for f in _user_docs() for line in machine_path_lines(f)]
    assert not found, "use repository-relative paths or placeholders:\n" + "\n".join(found)


def test_relative_links_resolve():
    found = [b for f in _user_docs() for b in broken_links(f)]
    assert not found, "\n".join(found)


@pytest.mark.parametrize(
    "line, bad",
    [
        ("measured in an earlier session", True),
        ("Sessions of the project", True),
        ("an ONNX Runtime session runs the graph", False),
        ("`ort.InferenceSession(path)`", False),
        ("a sessionless check", False),
    ],
)
def test_session_rule(line, bad):
    assert bool(SESSION.search(ONNX_SESSION.sub("", line))) is bad


@pytest.mark.parametrize(
    "line, bad",
    [
        ("so3pose demo --out /tmp/demo", True),
        ("`/work/study_lmo/data`", True),
        ("see /home/user/x", True),
        ("so3pose demo --out <out>", False),
        ("src/so3pose/assets/demo_small.pt", False),
        ("https://example.org/tmp/x", False),
    ],
)
def test_machine_path_rule(line, bad):
    assert bool(MACHINE_PATH.search(line)) is bad


def test_link_checker_finds_broken_links_and_anchors(tmp_path, monkeypatch):
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    (tmp_path / "b.md").write_text("# A `code` heading\n\n## Second part\n", encoding="utf-8")
    a = tmp_path / "a.md"
    a.write_text(
        "[ok](b.md) [ok](b.md#a-code-heading) [ok](b.md#second-part) [web](https://x.org/y)\n"
        "[missing](c.md) [bad anchor](b.md#third)\n"
        "```\n[in code](nowhere.md)\n```\n`[inline](nowhere.md)`\n",
        encoding="utf-8",
    )
    assert broken_links(a) == [
        "a.md: c.md (no such file)",
        "a.md: b.md#third (no heading #third)",
    ]
