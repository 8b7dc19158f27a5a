"""Check README.md and docs/*.md against the tree: links, anchors, paths and CLI commands.

    .venv/bin/python docs/check_docs.py

Prints one line per problem and exits 1 if there is any:

- a relative Markdown link whose file (or ``#anchor`` heading) does not exist;
- a backticked repository path (``twin/engines/native.py``, ``pipeline/cli/``) that is not there;
- a ``pipeline ...`` or ``flight-bundle ...`` command whose subcommand or ``--option`` is not in
  that command's ``--help``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PACKAGES = ("schemas", "twin", "pipeline", "flight_bundle", "missions", "tests", "benchmarks", "docs")
GROUPS = {"downlink", "update", "ops"}

LINK = re.compile(r"\]\(([^)\s]+)\)")
PATH = re.compile(r"`((?:" + "|".join(PACKAGES) + r")/[\w./-]*)`")
COMMAND = re.compile(r"(?:^|`)((?:pipeline|flight-bundle) [a-z][^`#\n]*)", re.MULTILINE)
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z-]*)")


def anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown page."""
    out = set()
    for line in page.read_text().splitlines():
        if line.startswith("#"):
            text = re.sub(r"[^\w\- ]", "", line.lstrip("#").strip().lower())
            out.add(text.replace(" ", "-"))
    return out


def link_problems(page: Path, text: str) -> list[str]:
    problems = []
    for target in LINK.findall(text):
        if target.startswith(("http://", "https://", "mailto:")):
            continue
        path, _, fragment = target.partition("#")
        file = (page.parent / path) if path else page
        if not file.exists():
            problems.append(f"link {target}: no such file")
        elif fragment and file.suffix == ".md" and fragment not in anchors(file):
            problems.append(f"link {target}: no heading #{fragment} in {file.name}")
    return problems


def path_problems(text: str) -> list[str]:
    return [
        f"path `{p}`: not in the tree"
        for p in PATH.findall(text)
        if not re.search(r"[<*]|__pycache__", p) and not (ROOT / p).exists()
    ]


def command_problems(text: str, helps: dict[tuple[str, ...], str | None]) -> list[str]:
    problems = []
    for command in COMMAND.findall(text):
        words = command.split(" | ")[0].replace("\\|", "|").split()
        argv = [words[0]]
        if len(words) > 1 and not words[1].startswith("-"):
            argv.append(words[1].split("|")[0])
            if argv[1] in GROUPS and len(words) > 2:
                argv.append(words[2].split("|")[0])
        key = tuple(argv)
        if key not in helps:
            env = dict(os.environ, PYTHONPATH=str(ROOT), COLUMNS="200")
            result = subprocess.run(
                [str(BIN / argv[0]), *argv[1:], "--help"], capture_output=True, text=True, env=env
            )
            helps[key] = result.stdout if result.returncode == 0 else None
        help_text = helps[key]
        if help_text is None:
            problems.append(f"command `{' '.join(argv)}`: --help fails")
            continue
        for option in OPTION.findall(command):
            if option != "--debug" and option not in help_text:
                problems.append(f"command `{' '.join(argv)}`: no option {option}")
    return problems


def main() -> int:
    helps: dict[tuple[str, ...], str | None] = {}
    count = 0
    for page in PAGES:
        text = page.read_text()
        for problem in link_problems(page, text) + path_problems(text) + command_problems(text, helps):
            print(f"{page.relative_to(ROOT)}: {problem}")
            count += 1
    return 1 if count else 0


if __name__ == "__main__":
    sys.exit(main())
