"""python -m vlash.bench.doc_tables [--check] [--root DIR]"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from vlash.bench import doc_tables
from vlash.cli_args import parse


@dataclass(frozen=True)
class DocTablesConfig:
    """Regenerate the docs' generated tables from docs/results (or, with --check, compare)."""

    check: bool = False  # change nothing; exit 1 on any difference
    root: Path = Path(".")  # the repository root


def main(argv: list[str] | None = None) -> int:
    args = parse(DocTablesConfig, argv, prog="python -m vlash.bench.doc_tables")
    results = args.root / "docs" / "results"
    if not args.check:
        for page in doc_tables.pages(args.root):
            text = page.read_text()
            fresh = doc_tables.update(text, results)
            if fresh != text:
                page.write_text(fresh)
                print(f"updated {page}")
    problems = doc_tables.check(args.root)
    for p in problems:
        print(p, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
