"""python -m vlash.bench.doc_tables [--check] [--root DIR]"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vlash.bench import doc_tables


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vlash.bench.doc_tables", description=__doc__)
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 on any difference")
    ap.add_argument("--root", type=Path, default=Path("."), help="the repository root")
    args = ap.parse_args(argv)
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
