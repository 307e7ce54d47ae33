"""The README and docs/ cannot rot silently: every ``eaog`` command of their shell blocks
parses as written, and every relative link and picture points to a file that exists."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from eaog.deploy.cli import build_parser
from tests.conftest import REPO

PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
#: ``eaog ...`` at a line's start, after ``sudo``, ``.venv/bin/`` or a ``&&``.
_COMMAND = re.compile(r"(?:^|&& |sudo )(?:\.venv/bin/)?eaog (?P<rest>.*)$")
_LINK = re.compile(r"\]\((?P<target>[^)#\s]+)(?:#[^)]*)?\)")


def _commands(page: Path) -> list[tuple[int, str]]:
    """(line, arguments) of every eaog command in the page's ``sh`` blocks."""
    found, shell = [], False
    for number, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
        if line.startswith("```"):
            shell = line.strip() in ("```sh", "```bash") if not shell else False
            continue
        if not shell:
            continue
        command = line.split(" #", 1)[0].strip()
        if (match := _COMMAND.search(command)) is not None:
            rest = match["rest"].split(" && ")[0].split(" | ")[0].rstrip(" &\\")
            found.append((number, rest))
    return found


def test_the_docs_hold_commands_at_all() -> None:
    assert sum(len(_commands(page)) for page in PAGES) > 40


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_eaog_command_of_a_page_parses(page: Path) -> None:
    parser = build_parser()
    refused = []
    for number, rest in _commands(page):
        try:
            parser.parse_args(shlex.split(rest))
        except SystemExit as stop:
            if stop.code not in (0, None):
                refused.append(f"{page.name}:{number}: eaog {rest}")
    assert refused == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_relative_link_of_a_page_exists(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    missing = [m["target"] for m in _LINK.finditer(text)
               if "://" not in m["target"] and not (page.parent / m["target"]).exists()]
    assert missing == []
