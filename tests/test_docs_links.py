"""Every link and every relative path the README and docs/ name resolves inside the repository:
a clone has nothing else (no sibling directories, no files of the authors' machines)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")            # [text](target)
CODE = re.compile(r"`[^`]*`")                    # an inline code span: no link there
UPWARD = re.compile(r"(?<![\w.])\.\./[\w./-]+")   # a relative path that climbs out of its page's directory


def broken_links(page: Path, root: Path) -> list[str]:
    """page's links (not URLs, not anchors) whose target is missing or outside root."""
    broken = []
    for n, line in enumerate(page.read_text().splitlines(), 1):
        for m in LINK.finditer(CODE.sub("", line)):
            target = m.group(1)
            if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                continue
            path = (page.parent / target.split("#", 1)[0]).resolve()
            if not path.is_relative_to(root) or not path.exists():
                broken.append(f"{page.name}:{n}: {target}")
    return broken


def paths_outside(page: Path, root: Path) -> list[str]:
    """The relative paths page names (linked or not) that lead outside root."""
    return [f"{page.name}:{n}: {m.group(0)}" for n, line in enumerate(page.read_text().splitlines(), 1)
            for m in UPWARD.finditer(line) if not (page.parent / m.group(0)).resolve().is_relative_to(root)]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_link_and_path_of_the_page_resolves_inside_the_repository(page):
    assert broken_links(page, ROOT) == []
    assert paths_outside(page, ROOT) == []


def test_the_checks_find_what_a_clone_lacks(tmp_path):
    repo = tmp_path / "repo"
    (repo / "docs").mkdir(parents=True)
    (repo / "docs" / "here.md").write_text("x\n")
    page = repo / "docs" / "page.md"
    page.write_text("[ok](here.md) [url](https://example.org) [anchor](#a) `Literal[bool](True)`\n"
                    "[gone](missing.md#x)\n"
                    "[outside](../../elsewhere.md) and `../shared/spec/SPEC.md`\n")
    (tmp_path / "elsewhere.md").write_text("exists, but not in the repository\n")
    assert broken_links(page, repo) == ["page.md:2: missing.md#x", "page.md:3: ../../elsewhere.md"]
    assert paths_outside(page, repo) == ["page.md:3: ../../elsewhere.md"]
    (repo / "README.md").write_text("see `../shared/spec/SPEC.md`\n")
    assert paths_outside(repo / "README.md", repo) == ["README.md:1: ../shared/spec/SPEC.md"]
