"""The documentation is self-contained: docs/model.md is the contract the code cites.

- No Python or Markdown file of the repository points outside it to the
  private specification, or cites it by its bare file name (the strings are
  assembled below so that this file does not match itself).
- Every relative Markdown link in README.md and docs/*.md names a file that
  exists in the repository, and its #anchor (if any) exists in that file.
- Every citation ``docs/model.md#anchor`` or ``docs/model.md §N`` in the code,
  tests and docs names an anchor or section that docs/model.md has.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "docs" / "model.md"

#: Directories that are not part of the project's sources (checked at any depth).
SKIP_DIRS = {".git", ".venv", "venv", "env", "renders", "build", "dist", "__pycache__",
             ".pytest_cache", ".mypy_cache", ".tox", "node_modules"}
#: Top-level directories that belong to the machinery around a checkout, not to the repository.
SKIP_TOP = {"shared"}

FORBIDDEN = ("../" + "shared", "shared/" + "MODEL" + ".md")
#: A bare citation of the private specification's file name (the public one is docs/model.md).
PRIVATE_NAME = re.compile(r"(?<![\w/.-])" + "MODEL" + r"\.md\b")

FENCE = re.compile(r"^\s*(```|~~~)")
CODE_SPAN = re.compile(r"(`+)(.+?)\1")
INLINE_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$")
HTML_ID = re.compile(r"<a\s+(?:id|name)=\"([^\"]+)\"")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
SECTION_NUMBER = re.compile(r"^(\d+(?:\.\d+)*)\.?(?:\s|$)")
CITE_ANCHOR = re.compile(r"docs/model\.md#([A-Za-z0-9_-]+)")
CITE_SECTION = re.compile(r"docs/model\.md[`'\"]*\s*(?:\(?\s*)§\s*(\d+(?:\.\d+)*)")


def project_files(*suffixes: str) -> list[Path]:
    """Files of the repository with one of ``suffixes``, outside SKIP_DIRS and SKIP_TOP."""
    out = []
    for path in ROOT.rglob("*"):
        if not path.is_file() or path.suffix not in suffixes:
            continue
        parts = path.relative_to(ROOT).parts
        if parts[0] in SKIP_TOP or any(p in SKIP_DIRS or p.endswith(".egg-info") for p in parts[:-1]):
            continue
        out.append(path)
    return sorted(out)


def markdown_docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def prose_lines(text: str):
    """(line number, line) of Markdown outside fenced code blocks, code spans blanked."""
    fenced = False
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield number, CODE_SPAN.sub("code", line)


def links(path: Path) -> list[tuple[int, str]]:
    """(line, target) of every inline link, image and reference definition in a Markdown file."""
    found = []
    for number, line in prose_lines(path.read_text(encoding="utf-8")):
        found += [(number, m.group(1)) for m in INLINE_LINK.finditer(line)]
        m = REFERENCE_DEF.match(line)
        if m:
            found.append((number, m.group(1)))
    return found


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading (lower case, punctuation dropped, spaces to hyphens)."""
    text = re.sub(r"<[^>]+>", "", heading).strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Explicit <a id> anchors and heading anchors of a Markdown file."""
    text = path.read_text(encoding="utf-8")
    found = set(HTML_ID.findall(text))
    for _, line in prose_lines(text):
        m = HEADING.match(line)
        if m:
            found.add(github_slug(m.group(2)))
    return found


def section_numbers(path: Path) -> set[str]:
    """Numbers of the numbered headings (``## 6. ...``, ``### 6.3 ...``) of a Markdown file."""
    found = set()
    for _, line in prose_lines(path.read_text(encoding="utf-8")):
        m = HEADING.match(line)
        if m and len(m.group(1)) >= 2:
            n = SECTION_NUMBER.match(m.group(2))
            if n:
                found.add(n.group(1))
    return found


def test_model_document_exists():
    assert MODEL.is_file(), "docs/model.md, the model and measurement contract, is missing"
    numbers = section_numbers(MODEL)
    assert {str(k) for k in range(1, 9)} <= numbers, f"numbered sections 1..8 expected, got {sorted(numbers)}"
    assert {"eq-1", "timer", "parameters", "initial-conditions", "integration", "measurements",
            "pictures", "figures"} <= anchors(MODEL)


def test_no_reference_outside_the_repository():
    offenders = []
    for path in project_files(".py", ".md"):
        for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if any(s in line for s in FORBIDDEN):
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, ("files point outside the repository (cite docs/model.md instead):\n"
                           + "\n".join(offenders))


def test_citations_name_the_public_document():
    offenders = []
    for path in project_files(".py", ".md"):
        for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if PRIVATE_NAME.search(line):
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, ("citations of a file users do not have (cite docs/model.md, with its § "
                           "or anchor):\n" + "\n".join(offenders))


@pytest.mark.parametrize("doc", markdown_docs(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc):
    assert doc.is_file()
    broken = []
    for number, target in links(doc):
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target):  # https:, mailto:, ...
            continue
        file_part, _, anchor = target.partition("#")
        where = f"{doc.relative_to(ROOT)}:{number}: ({target})"
        if not file_part:
            resolved = doc
        else:
            resolved = (doc.parent / file_part).resolve()
            if not resolved.is_relative_to(ROOT):
                broken.append(f"{where} points outside the repository")
                continue
            if not resolved.exists():
                broken.append(f"{where} names a missing file")
                continue
        if anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            broken.append(f"{where} names a missing anchor #{anchor} of {resolved.relative_to(ROOT)}")
    assert not broken, "broken links:\n" + "\n".join(broken)


def test_citations_of_the_model_document_resolve():
    ids = anchors(MODEL)
    numbers = section_numbers(MODEL)
    broken = []
    for path in project_files(".py", ".md"):
        if path == Path(__file__).resolve():
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        for m in CITE_ANCHOR.finditer(text):
            if m.group(1) not in ids:
                broken.append(f"{path.relative_to(ROOT)}: docs/model.md#{m.group(1)} (no such anchor)")
        for m in CITE_SECTION.finditer(text):
            if m.group(1) not in numbers:
                broken.append(f"{path.relative_to(ROOT)}: docs/model.md §{m.group(1)} (no such section)")
    assert not broken, "citations of docs/model.md that do not resolve:\n" + "\n".join(broken)


def test_the_readme_configuration_table_is_the_schema():
    """Every key of the schema has a description and a row in the README's table, which
    is exactly what ``python -m taichi_school.config.reference`` prints."""
    from taichi_school.config.reference import (DESCRIPTIONS, README_BEGIN, README_END,
                                                config_keys, config_table)
    keys = set(config_keys())
    assert keys == set(DESCRIPTIONS), (sorted(keys - set(DESCRIPTIONS)), sorted(set(DESCRIPTIONS) - keys))
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert README_BEGIN in text and README_END in text
    block = text.split(README_BEGIN, 1)[1].split(README_END, 1)[0].strip()
    assert block == config_table(), "README table is stale: python -m taichi_school.config.reference"
    for key in keys:
        assert f"| `{key}` |" in block
