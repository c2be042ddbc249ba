"""The documentation holds together: every relative link in README.md and docs/ points to a file that exists
(and, with a `#anchor`, to a heading of that file, by GitHub's anchor rule), the README stays short, and every
long page of docs/ has a table of contents that lists each of its sections."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from support import REPO_ROOT

README_MAX_LINES = 200
LONG_PAGE_LINES = 150          # a page longer than this needs a "## Contents" that links every "## " section
#: Pages another branch of issue 17 writes: a link to one may point nowhere until it is merged (its anchors
#: are checked as soon as it exists). Empty this once they are in.
WRITTEN_ELSEWHERE: set[str] = set()

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~)")
CODE_SPAN = re.compile(r"`[^`]*`")


def pages() -> list[Path]:
    return [REPO_ROOT / "README.md", *sorted((REPO_ROOT / "docs").rglob("*.md"))]


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    out, fenced = [], False
    for n, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line.lstrip()):
            fenced = not fenced
            continue
        if not fenced:
            out.append((n, line))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped (not `-` or `_`), spaces to hyphens."""
    text = re.sub(r"`([^`]*)`", r"\1", heading.strip().lower())
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading's anchor in `path`, the second and later of one name with -1, -2, ... as GitHub does."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(path.read_text(encoding="utf-8")):
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            base = slug(m.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")
    return out


def links_in(text: str) -> list[tuple[int, str]]:
    """(line number, target) of every link in the prose of `text` (not in code blocks or code spans)."""
    return [(n, m.group(1)) for n, line in prose_lines(text) for m in LINK.finditer(CODE_SPAN.sub("", line))]


def links(path: Path) -> list[tuple[int, str]]:
    return links_in(path.read_text(encoding="utf-8"))


def broken(path: Path) -> list[str]:
    problems = []
    for n, target in links(path):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):          # http:, https:, mailto: ...: not ours to check
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = f"{path.relative_to(REPO_ROOT)}:{n}: {target}"
        try:
            rel = dest.relative_to(REPO_ROOT).as_posix()
        except ValueError:
            problems.append(f"{where} (outside the repository)")
            continue
        if not dest.exists():
            if rel not in WRITTEN_ELSEWHERE:
                problems.append(f"{where} (no such file)")
            continue
        if anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{where} (no such heading in {rel})")
    return problems


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.relative_to(REPO_ROOT).as_posix())
def test_every_relative_link_points_to_a_file_and_heading_that_exist(page: Path) -> None:
    assert broken(page) == []


def test_readme_is_short_and_links_every_page_of_docs() -> None:
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= README_MAX_LINES
    linked = {(REPO_ROOT / t.partition("#")[0]).resolve() for _, t in links(REPO_ROOT / "README.md")}
    for page in sorted((REPO_ROOT / "docs").glob("*.md")):
        assert page.resolve() in linked, f"README.md does not link {page.relative_to(REPO_ROOT)}"


@pytest.mark.parametrize("page", sorted((REPO_ROOT / "docs").glob("*.md")), ids=lambda p: p.name)
def test_every_long_page_has_a_table_of_contents(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    if len(text.splitlines()) <= LONG_PAGE_LINES:
        return
    sections = [m.group(1) for _, line in prose_lines(text) if (m := re.match(r"## (.*)", line))]
    assert "Contents" in sections, f"{page.name} is long and has no '## Contents'"
    contents = text.split("## Contents", 1)[1].split("\n## ", 1)[0]
    listed = {target.lstrip("#") for _, target in links_in(contents)}
    missing = [s for s in sections if s != "Contents" and slug(s) not in listed]
    assert missing == [], f"{page.name}: sections missing from its contents"


@pytest.mark.parametrize("heading, anchor", [
    ("The status document (`status.json`, `/status.json`)", "the-status-document-statusjson-statusjson"),
    ("The AG_* parameters", "the-ag_-parameters"),
    ("Two commands (fresh machine, Python >= 3.11, `make`)", "two-commands-fresh-machine-python--311-make"),
    ("No heartbeat: `no vehicle yet`", "no-heartbeat-no-vehicle-yet"),
])
def test_slug_follows_githubs_rule(heading: str, anchor: str) -> None:
    assert slug(heading) == anchor


def test_broken_links_are_found(tmp_path, monkeypatch) -> None:
    import test_docs
    monkeypatch.setattr(test_docs, "REPO_ROOT", tmp_path)
    (tmp_path / "a.md").write_text("# A\n\n## Part one\n\n[ok](#part-one) [ok](b.md#b) [bad](#nope) [bad](c.md)\n"
                                   "```\n[in code](nowhere.md)\n```\n`[span](nowhere.md)` [web](https://x.y/z)\n",
                                   encoding="utf-8")
    (tmp_path / "b.md").write_text("# B\n", encoding="utf-8")
    problems = test_docs.broken(tmp_path / "a.md")
    assert len(problems) == 2 and "#nope" in problems[0] and "c.md" in problems[1]
