"""Every measured table in the docs is rendered from its results file in `docs/results/`.

A page holds a table between markers naming a registered renderer:

    <!-- table:NAME -->
    ... generated: never edit by hand ...
    <!-- /table:NAME -->

    python -m vlash.bench.doc_tables            # rewrite every marked table from its JSON
    python -m vlash.bench.doc_tables --check    # exit 1 naming each table that differs

`tests/bench/test_doc_tables.py` runs the check, so a page whose table and JSON disagree fails
the suite, as does a markdown table of decimal numbers outside any marker (a measured figure
typed by hand). Renderers live one module per results family (`GROUPS`); each exposes
`TABLES`, a tuple of `Table`.
"""

from __future__ import annotations

import importlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

GROUPS = (
    "methods",
    "headline",
    "serve",
    "rtc",
    "reaction",
    "engine",
    "delays",
    "v2",
    "manipulation",
    "demo",
    "monitor",
)
_MARK = re.compile(r"^<!-- (/?)table:([A-Za-z0-9_.-]+) -->$", re.M)
_DECIMAL = re.compile(r"(?<![\w.])\d*\.\d+")


@dataclass(frozen=True)
class Table:
    """`render(*payloads)` -> markdown, from the JSON of each file in `sources` (names under
    docs/results). It must be a function of the JSON only: the check re-runs it."""

    name: str
    sources: tuple[str, ...]
    render: Callable[..., str]


def md_row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def md_header(cells: list[str]) -> list[str]:
    """A markdown table's header row and its separator."""
    return [md_row(cells), "|" + "---|" * len(cells)]


def md(header: list[str], body: list[list[str]]) -> str:
    """A whole markdown table."""
    return "\n".join([*md_header(header), *map(md_row, body)])


@cache
def registry() -> dict[str, Table]:
    out: dict[str, Table] = {}
    for group in GROUPS:
        module = importlib.import_module(f"{__name__}.{group}")
        for table in module.TABLES:
            if table.name in out:
                raise ValueError(f"table {table.name!r} is registered twice")
            out[table.name] = table
    return out


def load(results: Path, name: str) -> Any:
    return json.loads((results / name).read_text())


def render(name: str, results: Path) -> str:
    """The block's body: the table, then the files it came from."""
    try:
        table = registry()[name]
    except KeyError:
        raise ValueError(
            f"no table renderer named {name!r} (known: {sorted(registry())})"
        ) from None
    body = table.render(*(load(results, s) for s in table.sources)).rstrip("\n")
    files = ", ".join(f"`docs/results/{s}`" for s in table.sources)
    return f"{body}\n\n<sub>Generated from {files} by `python -m vlash.bench.doc_tables`.</sub>\n"


@dataclass(frozen=True)
class Block:
    name: str
    body_start: int  # offsets into the page text: the body lies between the two markers
    body_end: int


def blocks(text: str) -> list[Block]:
    """The marked blocks of a page; unbalanced or nested markers are a ValueError."""
    out: list[Block] = []
    open_: tuple[str, int] | None = None
    for m in _MARK.finditer(text):
        closing, name = m.group(1) == "/", m.group(2)
        if not closing:
            if open_ is not None:
                raise ValueError(f"table:{name} opens inside table:{open_[0]}")
            open_ = (name, m.end() + 1)
        else:
            if open_ is None or open_[0] != name:
                raise ValueError(f"/table:{name} closes no open table:{name}")
            out.append(Block(name, open_[1], m.start()))
            open_ = None
    if open_ is not None:
        raise ValueError(f"table:{open_[0]} is never closed")
    return out


def update(text: str, results: Path) -> str:
    """The page with every block re-rendered."""
    out, last = [], 0
    for b in blocks(text):
        out += [text[last : b.body_start], render(b.name, results)]
        last = b.body_end
    return "".join(out) + text[last:]


def hand_typed_tables(text: str) -> list[int]:
    """Line numbers of markdown tables with a decimal number outside every block: a measured
    figure typed by hand. Code blocks are skipped."""
    inside = [(b.body_start, b.body_end) for b in blocks(text)]
    hits: list[int] = []
    in_code, offset, table_start, flagged = False, 0, 0, False
    for lineno, line in enumerate(text.splitlines(keepends=True), 1):
        if line.startswith("```"):
            in_code = not in_code
        is_row = not in_code and line.startswith("|")
        if not is_row:
            table_start, flagged = 0, False
        else:
            table_start = table_start or lineno
            if (
                not flagged
                and _DECIMAL.search(line)
                and not any(a <= offset < b for a, b in inside)
            ):
                hits.append(table_start)
                flagged = True
        offset += len(line)
    return hits


def pages(root: Path) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").rglob("*.md"))]


def check(root: Path) -> list[str]:
    """Every disagreement between a page and its results files, as messages."""
    results = root / "docs" / "results"
    problems: list[str] = []
    used: set[str] = set()
    for page in pages(root):
        text = page.read_text()
        rel = page.relative_to(root)
        try:
            found = blocks(text)
            fresh = update(text, results)
        except (ValueError, OSError, KeyError) as e:
            problems.append(f"{rel}: {e}")
            continue
        used |= {b.name for b in found}
        if fresh != text:
            stale = [
                b.name for b in found if text[b.body_start : b.body_end] != render(b.name, results)
            ]
            problems.append(f"{rel}: tables differ from their JSON: {', '.join(stale)}")
        for lineno in hand_typed_tables(text):
            problems.append(f"{rel}:{lineno}: a table of decimal numbers outside a table marker")
    for name in sorted(set(registry()) - used):
        problems.append(f"table {name!r} is registered but on no page")
    return problems
