"""The documentation's shape (issue 15): a short README that keeps the quick-start commands,
docs pages that each open with the question they answer, and relative links that resolve."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]

# [text](target) or [text](target "title"); images too. Code spans and fenced blocks are skipped.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
CODE_SPAN = re.compile(r"`[^`\n]*`")


def links(page: Path) -> list[str]:
    text = CODE_SPAN.sub("", FENCE.sub("", page.read_text(encoding="utf-8")))
    return LINK.findall(text)


def relative(target: str) -> bool:
    return not re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) and not target.startswith("//")


def first_heading(page: Path) -> str | None:
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    for line in text.splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
    return None


def test_docs_pages_exist():
    assert len(DOCS) >= 5, f"expected the README's detail in docs/*.md, found {[p.name for p in DOCS]}"


def test_readme_is_short():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= 150, f"README.md has {n} lines (at most 150: the detail belongs in docs/)"


def test_readme_keeps_the_quick_start_commands():
    text = README.read_text(encoding="utf-8")
    block = re.search(r"^## Quick start\n(.*?)(?=^## )", text, re.S | re.M)
    assert block, "README.md has no '## Quick start' section"
    commands = [line.split("#")[0].strip() for line in block.group(1).splitlines() if line.startswith("make ")]
    # .ci/run calls `make test`: it must stay the README's test command
    assert "make demo" in commands and "make test" in commands, commands


@pytest.mark.parametrize("page", DOCS, ids=lambda p: p.name)
def test_docs_page_opens_with_its_question(page):
    heading = first_heading(page)
    assert heading is not None, f"{page.name} has no heading"
    text = page.read_text(encoding="utf-8").lstrip()
    assert text.startswith("# "), f"{page.name} must start with its '# ...?' heading"
    assert heading.endswith("?"), f"{page.name}: first heading {heading!r} is not a question"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_resolve(page):
    bad = []
    for target in links(page):
        if not relative(target):
            continue
        if "#" in target:
            bad.append(f"{target} (anchor: link the page, name the section in the text)")
            continue
        if not (page.parent / target).resolve().exists():
            bad.append(f"{target} (no such file)")
    assert not bad, f"{page.relative_to(ROOT)}: {bad}"


def test_every_docs_page_is_linked_from_the_readme():
    targets = {(README.parent / t).resolve() for t in links(README) if relative(t)}
    unlinked = [p.name for p in DOCS if p.resolve() not in targets]
    assert not unlinked, f"docs pages the README does not link: {unlinked}"


def test_the_link_checks_can_fail(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# What?\n\nSee [gone](missing.md), [x](other.md#part) and `[not](a-link.md)`.\n")
    assert links(page) == ["missing.md", "other.md#part"]
    assert not (tmp_path / "missing.md").exists()
    page.write_text("# Not a question\n")
    assert not first_heading(page).endswith("?")
