"""Plain-text tables and JSON output shared by the demo and the benchmarks.

`write_json` is strict (a value that is not JSON is a TypeError) and portable (no path of the
writing machine: `portable_path`). A results file written before, or by another tool, gets the
same paths with

    python -m vlash.report portable docs/results/*.json
"""

from __future__ import annotations

import json
import math
import os
import platform
import posixpath
import re
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any, Literal

import numpy as np

from vlash.cli_args import option, parse, usage_error


def fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.{digits}f}"
    if isinstance(v, list | tuple):
        return ",".join(fmt(x, digits) for x in v) or "-"
    return str(v)


def table(
    rows: Sequence[Mapping[str, Any]], columns: Sequence[tuple[str, str]], digits: int = 3
) -> str:
    """columns: (key, header) pairs."""
    cells = [[h for _, h in columns]] + [[fmt(r.get(k), digits) for k, _ in columns] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def machine() -> dict[str, Any]:
    """Which machine produced a number (benchmarks must say)."""
    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    except ImportError:
        pass
    return info


def write_json(path: str | Path | None, payload: Mapping[str, Any]) -> None:
    """Write `payload` as indented JSON to `path` (nothing when `path` is empty).

    Strict: only JSON's own types go in, plus numpy scalars and arrays (as numbers and lists)
    and `Path`s (as strings). Anything else (a tensor, a dataclass, a set, an object) is a
    `TypeError` naming where it sits (`$.policy._w[0]`): a value that does not serialize is
    a bug in the caller, never a string like "tensor([...])" in a results file.

    Portable: every string (and key) goes through `portable`, so a results file written on
    one machine holds no path of that machine (see `portable` for the rule).
    """
    if not path:
        return
    text = dumps(payload)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def dumps(payload: Any) -> str:
    """The text `write_json` writes: `json.dumps(jsonable(payload), indent=2)` and a newline."""
    return json.dumps(jsonable(payload), indent=2) + "\n"


def jsonable(o: Any, where: str = "$") -> Any:
    """`o` as plain JSON values, strings made `portable`; a TypeError for anything else."""
    if o is None or isinstance(o, bool | int | float):
        return o
    if isinstance(o, str):
        return portable(o)
    if isinstance(o, PurePath):
        return portable(str(o))
    if isinstance(o, np.generic):
        return jsonable(o.item(), where)
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist(), where)
    if isinstance(o, Mapping):
        out = {}
        for k, v in o.items():
            if isinstance(k, PurePath | np.generic):
                k = jsonable(k, where)
            if not (k is None or isinstance(k, str | bool | int | float)):
                raise TypeError(f"{where}: key {k!r} ({type(k).__name__}) is not a JSON key")
            key = portable(k) if isinstance(k, str) else k
            out[key] = jsonable(v, f"{where}.{k}")
        return out
    if isinstance(o, list | tuple):
        return [jsonable(v, f"{where}[{i}]") for i, v in enumerate(o)]
    raise TypeError(
        f"{where}: a {type(o).__module__}.{type(o).__qualname__} is not JSON; "
        "convert it to numbers, strings, lists or dicts before writing"
    )


# ---------------------------------------------------------------------------------------------
# portable paths

_PACKAGE = Path(__file__).resolve().parent  # .../src/vlash, or .../site-packages/vlash
_TMP_ROOTS = ("/tmp", "/var/tmp")
_HOME_ROOTS = ("/home", "/Users")  # /home/<user>/..., /Users/<user>/...
# an absolute POSIX path inside a string: at its start or after a space, `=`, `:`, `(`, `[`,
# `,` or a quote, up to a space, quote, bracket, `,`, `;` or `:` (a list like `/a/b:/c/d` is
# two paths); at least two components (`/a/b`) so "10 /s" is left alone
_EMBEDDED = re.compile(r"(?<![^\s=:(\[,'\"])/[^\s/\"'(),;:]+(?:/[^\s\"'(),;:]*)+")


def _repo_root() -> str | None:
    root = _PACKAGE.parents[1]
    return (
        str(root) if (root / "pyproject.toml").is_file() and _PACKAGE.parent.name == "src" else None
    )


def _under(path: str, root: str) -> str | None:
    """`path` relative to `root` ("." for the root itself), or None."""
    root = root.rstrip("/")
    if not root:
        return None
    if path == root:
        return "."
    if path.startswith(root + "/"):
        return path[len(root) + 1 :]
    return None


def _bases() -> list[str]:
    """The directories a path is made relative to: the repository, then the current directory
    unless that is `/`, a home directory or a temp root (then it says nothing)."""
    bases: list[str] = []
    root = _repo_root()
    if root:
        bases += [root, os.path.realpath(root)]
    cwd = os.getcwd()
    trivial = {"/", *_TMP_ROOTS, tempfile.gettempdir(), str(Path.home())}
    if cwd not in trivial and os.path.dirname(cwd) not in _HOME_ROOTS:
        bases += [cwd, os.path.realpath(cwd)]
    return bases


def portable_path(path: str) -> str:
    """One absolute path, written so that it names the same thing on any machine.

    The rule, first match wins (lexical: the path need not exist):

    1. inside this repository, or the current directory -> relative to it:
       `/work/main/src/vlash/assets/manip` -> `src/vlash/assets/manip`,
       `<cwd>/outputs/demo` -> `outputs/demo` (not when the current directory is `/`,
       a home directory or a temp root);
    2. inside a vlash package elsewhere (another checkout's `src/vlash/`, or an installed
       `site-packages/vlash/`), when its next component is part of this package ->
       `src/vlash/...`, the repository path of the same file:
       `/tmp/ci-clone/src/vlash/assets/delays/x` -> `src/vlash/assets/delays/x`;
    3. another installed package -> `<site-packages>/...` (`dist-packages` too);
    4. a home directory (`/home/<user>/`, `/Users/<user>/`, `/root/`, `~`) -> `~/...`;
    5. a temp directory (`/tmp/`, `/var/tmp/`, `tempfile.gettempdir()`) -> `<tmp>/...`,
       everything below the temp root kept: `/tmp/lra/harness.py` -> `<tmp>/lra/harness.py`;
    6. anywhere else -> `<abs>/` and its last two components (`/data/ckpt/run3/model` ->
       `<abs>/run3/model`): the only rule that drops anything, a directory of another
       machine that a reader could not open anyway.

    Not absolute, or `/` itself -> unchanged.
    """
    if not path.startswith("/"):
        return path
    norm = "/" + posixpath.normpath(path).lstrip("/")
    if norm == "/":
        return path
    for base in _bases():
        rel = _under(norm, base)
        if rel is not None:
            return rel
    parts = norm.split("/")[1:]
    for i, part in enumerate(parts[:-1]):
        if part in ("src", "site-packages", "dist-packages") and parts[i + 1] == "vlash":
            rest = parts[i + 2 :]
            if not rest or (_PACKAGE / rest[0]).exists():
                return "/".join(["src", "vlash", *rest])
    for i, part in enumerate(parts):
        if part in ("site-packages", "dist-packages"):
            return "/".join(["<site-packages>", *parts[i + 1 :]])
    home = [str(Path.home()), "/root"] + [
        f"{r}/{parts[1]}" for r in _HOME_ROOTS if len(parts) > 1 and f"/{parts[0]}" == r
    ]
    for root in home:
        rel = _under(norm, root)
        if rel is not None:
            return "~" if rel == "." else f"~/{rel}"
    for root in (*_TMP_ROOTS, tempfile.gettempdir()):
        rel = _under(norm, root)
        if rel is not None:
            return "<tmp>" if rel == "." else f"<tmp>/{rel}"
    return "/".join(["<abs>", *parts[-2:]])


def portable(text: str) -> str:
    """`text` with each absolute path in it made portable (`portable_path`): the whole string
    when it is one path, else each embedded `/a/b...` (a path inside a sentence or a command)."""
    if text.startswith("/") and not any(c.isspace() for c in text):
        return portable_path(text)
    return _EMBEDDED.sub(_portable_match, text)


def _portable_match(m: re.Match[str]) -> str:
    token = m.group(0)
    trail = len(token) - len(token.rstrip(".:"))
    head, tail = token[: len(token) - trail], token[len(token) - trail :]
    return portable_path(head) + tail


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def make_portable(path: str | Path) -> bool:
    """Rewrite one results file (JSON, or JSON lines) in place with every string `portable`,
    keeping its layout: only the strings that change are re-encoded. True when it changed."""
    path = Path(path)
    old = path.read_text()

    def fix(m: re.Match[str]) -> str:
        s = json.loads(m.group(0))
        new = portable(s)
        return m.group(0) if new == s else json.dumps(new, ensure_ascii=m.group(0).isascii())

    new = _JSON_STRING.sub(fix, old)
    if new == old:
        return False
    docs = [old] if path.suffix != ".jsonl" else [x for x in old.splitlines() if x.strip()]
    fixed = [new] if path.suffix != ".jsonl" else [x for x in new.splitlines() if x.strip()]
    for a, b in zip(docs, fixed, strict=True):
        if jsonable(json.loads(a)) != json.loads(b):
            raise ValueError(f"{path}: the rewrite changed more than its paths")
    path.write_text(new)
    return True


@dataclass(frozen=True)
class ReportConfig:
    """Results files: `portable FILE...` rewrites each with its machine paths made portable."""

    command: Literal["portable"] = option(
        help="portable: rewrite results files with portable paths, in place"
    )
    files: tuple[Path, ...] = option(help="the results files (JSON or JSONL)")


def main(argv: Sequence[str] | None = None) -> int:
    prog = "python -m vlash.report"
    args = parse(ReportConfig, argv, prog=prog, positional=("command", "files"))
    if not args.files:
        raise usage_error(prog, "portable: name at least one results file")
    for file in args.files:
        print(f"{file}: {'rewritten' if make_portable(file) else 'unchanged'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
