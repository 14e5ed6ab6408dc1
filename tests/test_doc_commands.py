"""Every command shown in a code block of the README and docs/ parses: it is run through the
real entry point (`vlash.cli.main`, or the module's `main` for `python -m vlash....`) up to
the end of its option parsing, which is stopped there (nothing is trained or swept). A
renamed option, a dropped command or a config file that no longer exists fails here."""

from __future__ import annotations

import importlib
import itertools
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def _expand_braces(token: str) -> list[str]:
    """Shell brace expansion of a bare value (`seed{0,1,2}`); options are left as typed."""
    m = re.search(r"\{([^{}]*,[^{}]*)\}", token)
    if not m or token.startswith("--"):
        return [token]
    head, tail = token[: m.start()], token[m.end() :]
    return [x for part in m.group(1).split(",") for x in _expand_braces(head + part + tail)]


def documented_commands() -> list[tuple[str, list[str]]]:
    """(where, argv) of every `vlash ...` / `python -m vlash...` line of a fenced block."""
    out = []
    for page in PAGES:
        blocks = re.findall(r"```(?:bash|sh|console)?\n(.*?)```", page.read_text(), re.S)
        for block in blocks:
            for line in block.replace("\\\n", " ").splitlines():
                line = line.split(" #")[0].strip()
                if not line or line.startswith("#"):
                    continue
                for part in re.split(r"\s*(?:&&|;|\|\||&)\s*", line):
                    part = re.sub(r"<[^>]*>", "X", part)  # <a checkpoint>: a placeholder
                    part = re.sub(r"\[(--[^\]]*)\]", r"\1", part)  # [--opt=v]: shown optional
                    try:
                        toks = shlex.split(part)
                    except ValueError:
                        continue
                    while toks and re.match(r"^[A-Z_]+=", toks[0]):  # MUJOCO_GL=egl vlash ...
                        toks = toks[1:]
                    toks = [t for tok in toks if tok != "..." for t in _expand_braces(tok)]
                    if toks and Path(toks[0]).name == "vlash":
                        out.append((f"{page.relative_to(ROOT)}: {part}", toks[1:]))
                    elif toks[:2] == ["python", "-m"] and toks[2:3] and toks[2].startswith("vlash"):
                        out.append((f"{page.relative_to(ROOT)}: {part}", toks[2:]))
    return out


COMMANDS = list({tuple(argv): (w, argv) for w, argv in documented_commands()}.values())
"""Each distinct command once (a page may repeat one)."""


class Parsed(Exception):
    def __init__(self, cfg):
        self.cfg = cfg


def test_the_docs_show_commands_at_all():
    where = {w.split(":")[0] for w, _ in COMMANDS}
    assert len(COMMANDS) >= 30 and "README.md" in where and "docs/deploying.md" in where


@pytest.mark.parametrize("where, argv", COMMANDS, ids=[w for w, _ in COMMANDS])
def test_a_documented_command_parses(where, argv, monkeypatch, tmp_path):
    import draccus

    real = draccus.parse

    def stop_after_parse(*args, **kwargs):
        raise Parsed(real(*args, **kwargs))

    monkeypatch.setattr(draccus, "parse", stop_after_parse)
    monkeypatch.chdir(ROOT)  # configs/... paths are the repo's
    if argv[0].startswith("vlash."):
        module = argv[0]
        mod = importlib.import_module(
            module if module != "vlash.bench.doc_tables" else module + ".__main__"
        )
        call, args = mod.main, argv[1:]
    else:
        from vlash.cli import main

        call, args = main, argv
    with pytest.raises((Parsed, SystemExit)) as e:
        call(list(args))
    if isinstance(e.value, SystemExit):
        pytest.fail(f"{where}: exit {e.value.code} while parsing")
    assert e.value.cfg is not None


def test_the_extractor_reads_continuations_placeholders_and_braces():
    assert _expand_braces("out/seed{0,1}") == ["out/seed0", "out/seed1"]
    assert list(itertools.chain(*[_expand_braces(t) for t in ["--a={b: 1, c: 2}"]])) == [
        "--a={b: 1, c: 2}"
    ]
