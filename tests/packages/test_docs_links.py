"""The README stays a short guide, and the documentation's links and paths point at files."""
import re
from pathlib import Path
from typing import Iterator, List, Set, Tuple

import pytest

from repo_paths import ROOT

README_MAX_LINES = 300

#: [text](target): the target up to a space or ')' (titles and images alike).
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
#: A path in backticks that starts with one of the repository's own top-level folders.
CODE = re.compile(r"`([^`\s]+)`")
#: Characters that mark a path as a pattern or placeholder, not a file (`<robot>.yaml`, `*.md`).
PLACEHOLDER = re.compile(r"[<>*{}$|]|\.\.\.|NAME|/X\b")
FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)


def documents() -> List[Path]:
    """README, CHANGELOG, docs/*.md and the results' READMEs and histories."""
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md"] + sorted((ROOT / "docs").glob("*.md"))
    files += sorted((ROOT / "results").glob("**/README.md"))
    files += sorted((ROOT / "results").glob("**/HISTORY.md"))
    return [f for f in files if f.exists()]


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, code marks and punctuation dropped, spaces to
    hyphens."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> Set[str]:
    text = FENCE.sub("", path.read_text())
    return {slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", text, re.MULTILINE)}


def links(path: Path) -> Iterator[Tuple[int, str]]:
    """(line, target) of every relative link (not http:, mailto:, ...)."""
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        for m in LINK.finditer(line):
            target = m.group(1)
            if not re.match(r"^[a-z][a-z0-9+.-]*:", target):
                yield lineno, target


def code_paths(path: Path) -> Iterator[Tuple[int, str]]:
    """(line, path) of every backticked repository path (`results/table1/`, `docs/nodes.md`),
    outside code blocks (those hold commands, with their output paths)."""
    tops = {p.name for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith(".")}
    tops -= {"out", "data", "runs"}                 # made by runs, not in a clone
    text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), path.read_text())
    for lineno, line in enumerate(text.splitlines(), 1):
        for m in CODE.finditer(line):
            token = m.group(1).rstrip(".,;:")
            if "/" in token and token.split("/")[0] in tops and not PLACEHOLDER.search(token):
                yield lineno, token


def broken_links(path: Path, root: Path = ROOT) -> List[str]:
    """One line per link whose file or heading is missing (file:line: target (why))."""
    problems = []
    for lineno, target in links(path):
        file_part, _, fragment = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = "%s:%d: %s" % (path.relative_to(root), lineno, target)
        if not dest.exists():
            problems.append(where + " (no such file)")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            problems.append(where + " (no heading #%s there)" % fragment)
    return problems


def test_readme_is_a_short_guide():
    lines = (ROOT / "README.md").read_text().count("\n")
    assert lines <= README_MAX_LINES, "README.md has %d lines (at most %d: move detail into " \
                                      "docs/)" % (lines, README_MAX_LINES)


def test_the_readme_points_into_docs():
    targets = {t.partition("#")[0] for _, t in links(ROOT / "README.md")}
    assert {"docs/nodes.md", "docs/ros_graph.md", "results/README.md", "CHANGELOG.md"} <= targets


@pytest.mark.parametrize("path", documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_at_files(path):
    assert broken_links(path) == []


@pytest.mark.parametrize("path", documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_backticked_paths_exist(path):
    missing = ["%s:%d: `%s`" % (path.relative_to(ROOT), n, p) for n, p in code_paths(path)
               if not (ROOT / p).exists()]
    assert missing == []


def test_the_checks_can_fail(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# A heading\n\nSee [there](missing.md), [here](#a-heading), "
                    "[nowhere](#no-heading), [http](https://example.org/x) and "
                    "[self](page.md#a-heading).\n")
    assert broken_links(page, root=tmp_path) == [
        "page.md:3: missing.md (no such file)",
        "page.md:3: #no-heading (no heading #no-heading there)"]
    assert slug("The safety chain under faults (`make chaos`)") == \
        "the-safety-chain-under-faults-make-chaos"
    assert slug("pose_ekf_node (cqtd_ros1)") == "pose_ekf_node-cqtd_ros1"
    page.write_text("`docs/no_such_page.md`, `results/table1/` and `docs/<robot>.md`\n")
    assert [p for _, p in code_paths(page)] == ["docs/no_such_page.md", "results/table1/"]
