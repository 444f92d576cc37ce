"""The documentation stands on its own and says only what is there.

* No file of the repository refers to notes outside it (a clone must hold every convention the code
  relies on: docs/ does).
* Every repository path that docs/, README.md and mission/README.md cite exists; a cited test
  (``tests/<folder>/<file>.py::<name>``) is defined in that file; every relative link reaches its file and,
  with ``#anchor``, a heading of it. Renaming a test, a module or a heading without the docs fails here.
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md", ROOT / "mission" / "README.md"]
# Spelled in pieces so that this file does not match itself.
OUTSIDE = ("DESIGN" + ".md", ".." + "/shared", "/work" + "/shared")
# A path inside the repository, optionally with ::test_name; not part of a longer word (tilt-gcs/...).
CITED_PATH = re.compile(r"(?<![\w./-])((?:tiltsitl|gcs|tests|bench|mission|docs)/[\w./-]*)(?:::(\w+))?")
LINK = re.compile(r"\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$")
CODE_FENCE = "```"


def repository_files() -> list[Path]:
    """Tracked files and new ones not ignored (git), else every file outside the usual build folders."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                             capture_output=True, check=True).stdout
        return [ROOT / p for p in out.decode().split("\0") if p and (ROOT / p).is_file()]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (an unpacked archive)
        skip = {".git", ".venv", "out", "__pycache__", ".pytest_cache"}
        return [p for p in ROOT.rglob("*") if p.is_file() and not skip & set(p.relative_to(ROOT).parts)]


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link in a heading anchors by its text
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    found, fenced = set(), False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith(CODE_FENCE):
            fenced = not fenced
        elif not fenced and (m := HEADING.match(line)):
            found.add(slug(m.group(1)))
    return found


def defined_names(path: Path) -> set[str]:
    """Functions and classes defined in a Python file, at module level or in a class."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            names.add(node.name)
            names.update(n.name for n in node.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)))
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            names.add(node.name)
    return names


def citations(path: Path) -> list[tuple[str, str | None]]:
    """(repository path, name after '::' or None) for every path the document cites."""
    out = []
    for m in CITED_PATH.finditer(path.read_text(encoding="utf-8")):
        out.append((m.group(1).rstrip("."), m.group(2)))
    return out


def test_no_file_refers_outside_the_repository():
    offenders = []
    for path in repository_files():
        data = path.read_bytes()
        offenders += [f"{path.relative_to(ROOT)}: {word}" for word in OUTSIDE if word.encode() in data]
    assert not offenders, "files that cite notes outside the repository:\n" + "\n".join(offenders)


def test_the_documents_cite_tests_and_modules():
    """Guard against a vacuous check: the corrections page cites tests by name, the README modules."""
    assert sum(1 for _, name in citations(ROOT / "docs" / "paper-corrections.md") if name) >= 20
    assert len(citations(ROOT / "README.md")) >= 20


@pytest.mark.parametrize("doc", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_cited_path_exists_and_every_cited_test_is_defined(doc):
    missing = []
    for rel, name in citations(doc):
        target = ROOT / rel
        if not target.exists():
            missing.append(f"{rel}: no such file or folder")
        elif name is not None and name not in defined_names(target):
            missing.append(f"{rel}::{name}: not defined in {rel}")
    assert not missing, f"{doc.relative_to(ROOT)} cites what is not there:\n" + "\n".join(missing)


@pytest.mark.parametrize("doc", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_reaches_its_file_and_heading(doc):
    broken = []
    for m in LINK.finditer(doc.read_text(encoding="utf-8")):
        link = m.group(1)
        if re.match(r"[a-z]+:", link):  # http:, https:, mailto:
            continue
        file_part, _, anchor = link.partition("#")
        target = (doc.parent / file_part).resolve() if file_part else doc
        if not target.exists():
            broken.append(f"{link}: no such file")
        elif anchor and target.suffix == ".md" and anchor not in anchors(target):
            broken.append(f"{link}: no heading with that anchor in {target.name}")
    assert not broken, f"{doc.relative_to(ROOT)} has broken links:\n" + "\n".join(broken)
