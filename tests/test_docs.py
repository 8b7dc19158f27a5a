"""The front door and docs/ match the tree: links, anchors, paths, and the CLI they show."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _checker():
    spec = importlib.util.spec_from_file_location("check_docs", ROOT / "docs" / "check_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_links_anchors_and_paths_resolve():
    docs = _checker()
    problems = [
        f"{page.relative_to(ROOT)}: {problem}"
        for page in docs.PAGES
        for problem in docs.link_problems(page, page.read_text()) + docs.path_problems(page.read_text())
    ]
    assert problems == []


def test_the_readme_is_a_front_door():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 250


@pytest.mark.slow
def test_every_command_and_option_shown_exists():
    docs = _checker()
    helps: dict = {}
    problems = [
        f"{page.relative_to(ROOT)}: {problem}"
        for page in docs.PAGES
        for problem in docs.command_problems(page.read_text(), helps)
    ]
    assert problems == []
