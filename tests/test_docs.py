"""The documentation is self-contained: docs/model.md is the contract the code cites.

- No Python or Markdown file of the repository points outside it to the
  private specification, or cites it by its bare file name (the strings are
  assembled below so that this file does not match itself).
- Every relative Markdown link in README.md, CHANGELOG.md and docs/*.md names a
  file that exists in the repository, and its #anchor (if any) exists in that file.
- Every citation ``docs/model.md#anchor`` or ``docs/model.md §N`` in the code,
  tests and docs names an anchor or section that docs/model.md has.
- The README is a front page: at most :data:`README_MAX_LINES` lines, its two
  commands first (CI runs the line after the "# install the test extras" comment),
  and a link to every page of docs/.
- Every ``taichi-school COMMAND --option`` in a shell block of the docs is a command
  and an option the command line has.
- The configuration table of docs/configuration.md is what the schema generates.
"""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "docs" / "model.md"
README = ROOT / "README.md"
CONFIGURATION = ROOT / "docs" / "configuration.md"
#: The README is the front page; the detail lives in docs/.
README_MAX_LINES = 200
#: The comment line before the test command, as .ci/run finds it.
TEST_COMMAND_COMMENT = "# install the test extras"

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
    return [README, ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]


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


def test_the_configuration_table_is_the_schema():
    """docs/configuration.md's table is exactly what
    ``python -m taichi_school.config.reference docs/configuration.md`` writes, with a
    row and a description for every key of the schema."""
    from taichi_school.config.reference import README_BEGIN, README_END, config_keys, with_table
    text = CONFIGURATION.read_text(encoding="utf-8")
    assert text.count(README_BEGIN) == 1 and text.count(README_END) == 1
    assert text == with_table(text), ("docs/configuration.md's table is stale: "
                                      "python -m taichi_school.config.reference docs/configuration.md")
    block = text.split(README_BEGIN, 1)[1].split(README_END, 1)[0]
    meanings = {}
    for line in block.strip().splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        meanings[cells[0].strip("`")] = cells[-1]
    keys = set(config_keys())
    assert set(meanings) == keys, (sorted(keys - set(meanings)), sorted(set(meanings) - keys))
    assert not [k for k, m in meanings.items() if not m], "keys without a description"


def test_regenerating_the_table_replaces_only_the_block():
    from taichi_school.config.reference import README_BEGIN, README_END, config_table, with_table
    page = f"intro\n\n{README_BEGIN}\n| stale |\n{README_END}\n\nafter\n"
    assert with_table(page) == f"intro\n\n{README_BEGIN}\n{config_table()}\n{README_END}\n\nafter\n"
    with pytest.raises(ValueError):
        with_table("a page without the markers")


def test_the_readme_is_a_front_page():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, (f"README.md has {len(lines)} lines (at most "
                                            f"{README_MAX_LINES}): move the detail to docs/")
    first_block = lines[lines.index("```bash") + 1:lines.index("```")]
    comments = [k for k, line in enumerate(first_block) if line.startswith("# install")]
    assert len(comments) == 2, "the README's first block holds the two commands, each after its comment"
    assert first_block[comments[0]].startswith("# install and run the quickstart")
    assert first_block[comments[1]].startswith(TEST_COMMAND_COMMENT)
    # .ci/run runs the line after the comment: sed -n '/^# install the test extras/{n;p;q}'
    test_command = first_block[comments[1] + 1]
    assert test_command.startswith("python3 -m venv") and test_command.endswith("&& pytest")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert f"/^{TEST_COMMAND_COMMENT}/" in ci and "README.md" in ci
    assert lines.index("```bash") < 5, "the two commands come first"


def test_the_readme_maps_every_page():
    linked = {(README.parent / target.partition("#")[0]).resolve() for _, target in links(README)}
    missing = [p.name for p in sorted((ROOT / "docs").glob("*.md")) if p.resolve() not in linked]
    assert not missing, f"pages of docs/ the README's map does not link: {missing}"
    assert (ROOT / "CHANGELOG.md").resolve() in linked


def shell_commands(path: Path) -> list[tuple[int, str]]:
    """(line, command) of every command in the ``bash``/``sh`` blocks of a Markdown file,
    continuation lines joined and comments dropped."""
    found, block, pending, start = [], False, "", 0
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if FENCE.match(line):
            block = not block and line.strip().strip("`~") in ("bash", "sh", "shell", "console")
            continue
        if not block:
            continue
        if not pending:
            start = number
        text = line.split(" #", 1)[0] if not line.lstrip().startswith("#") else ""
        if text.rstrip().endswith("\\"):
            pending += text.rstrip()[:-1] + " "
            continue
        found.append((start, pending + text))
        pending = ""
    return found


def cli_commands():
    """taichi-school's subcommand parsers by name."""
    import argparse

    from taichi_school.cli.app import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, sub.choices


@pytest.mark.parametrize("doc", markdown_docs(), ids=lambda p: str(p.relative_to(ROOT)))
def test_documented_commands_and_options_exist(doc):
    parser, commands = cli_commands()
    wrong = []
    for number, command in shell_commands(doc):
        for part in re.split(r"&&|;|\|", command):
            try:
                words = shlex.split(part)
            except ValueError:
                continue
            if not words or words[0] != "taichi-school":
                continue
            where = f"{doc.relative_to(ROOT)}:{number}: {part.strip()}"
            if len(words) == 1 or words[1].startswith("-"):
                options = parser._option_string_actions
            elif words[1] not in commands:
                wrong.append(f"{where}: no command {words[1]!r}")
                continue
            else:
                options = commands[words[1]]._option_string_actions
            for word in words[2:]:
                flag = word.split("=", 1)[0]
                if flag.startswith("-") and flag not in options:
                    wrong.append(f"{where}: {words[1]} has no option {flag}")
    assert not wrong, "commands of the docs the command line does not have:\n" + "\n".join(wrong)
