"""The repository's Markdown as tests read it: the README and docs/*.md, their code blocks, links.

Code blocks are searched in every page (README first), so a snippet that moves from the README
to a docs page is still found, and still run, by the test that runs it.
"""

from __future__ import annotations

import re
from pathlib import Path

from bench.report import holding, markdown_files
from tests.paths import REPO

__all__ = ["REPO", "anchors", "code_blocks", "holding", "markdown_files", "relative_links"]

FENCE = re.compile(r"^```.*?^```", flags=re.S | re.M)
LINK = re.compile(r"\]\(([^)\s]+)\)")  # [text](target) and ![alt](target)


def code_blocks(language: str, pages: list[Path] | None = None) -> list[str]:
    """Every fenced ``language`` block, in page order (README.md, then docs/*.md by name)."""
    blocks: list[str] = []
    for page in pages if pages is not None else markdown_files():
        blocks += re.findall(rf"```{language}\n(.*?)```", page.read_text(), flags=re.S)
    return blocks


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text())
    return {slug(line.lstrip("#")) for line in text.splitlines() if re.match(r"#+ ", line)}


def relative_links(page: Path) -> list[str]:
    """The page's link targets that are not URLs (code blocks left out)."""
    targets = LINK.findall(FENCE.sub("", page.read_text()))
    return [target for target in targets if not re.match(r"[a-z]+:", target)]
