"""One command-line grammar for every vlash command: draccus, as LeRobot's CLIs.

Every command's options are one typed frozen dataclass, parsed by `parse`: `--a.b=c` sets a
(nested) field, `--config_path=FILE.yaml` reads a YAML of the same fields first, and `--help`
lists every field with its type, default, and valid choices (`Literal` fields by draccus,
registry-backed ones through `option(..., help=...)`).

The few spellings draccus alone rejects but a shell user types are rewritten before draccus
sees them, so argparse-era commands keep working: `--flag` for a bool field means
`--flag=true`; a sequence field takes `--xs=a,b`, `--xs a b` or `--xs=[a,b]` (an empty
`--xs` is the empty sequence); `--some-name` is `--some_name`; a field declared with
`option(..., bare=V)` reads a bare `--field` as `--field=V`. A value for a str or Path field
is kept as typed (draccus alone reads it as YAML: `--task=yes` became 'True').
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

_BARE = "vlash_bare"


def option(default: Any = dataclasses.MISSING, *, help: str | None = None, bare: Any = None) -> Any:
    """A dataclass field whose `--help` text is computed (a registry's valid names) and, with
    `bare`, the value a bare `--field` stands for. Sequence defaults are copied per instance."""
    metadata: dict[str, Any] = {}
    if help is not None:
        metadata["custom_args"] = {"help": help}
    if bare is not None:
        metadata[_BARE] = bare
    if isinstance(default, (list, dict, set)):
        value = default
        return dataclasses.field(default_factory=lambda: type(value)(value), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _unwrap_optional(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _is_sequence(tp: Any) -> bool:
    # get_origin of typing.Sequence[X] is collections.abc.Sequence
    return typing.get_origin(tp) in (tuple, list, Sequence) or tp in (tuple, list)


def _lookup(cls: type, dotted: str) -> tuple[Any, dataclasses.Field | None, bool]:
    """The type, field and optional-ness of `--a.b.c` in `cls`, or (None, None, False) when
    it names no field (a choice-registry subclass's own field, say: draccus then decides)."""
    tp: Any = cls
    f: dataclasses.Field | None = None
    for part in dotted.split("."):
        tp = _unwrap_optional(tp)
        if not dataclasses.is_dataclass(tp):
            return None, None, False
        hints = typing.get_type_hints(tp)
        fields = {x.name: x for x in dataclasses.fields(tp)}
        if part not in fields:
            return None, None, False
        f, tp = fields[part], hints[part]
    return _unwrap_optional(tp), f, _unwrap_optional(tp) is not tp


_NONE = ("null", "None", "none", "~")


def _quoted(tp: Any, raw: str, optional: bool) -> str:
    """`raw` for a field of type `tp` as draccus must read it: draccus reads every value as
    YAML first, so a str field given `yes` became 'True', `0.10` '0.1' and `a: b` a dict's
    repr; a YAML single-quoted scalar keeps the text as typed (null stays None where the
    field is optional)."""
    if tp in (str, Path) and not (optional and raw in _NONE):
        return "'" + raw.replace("'", "''") + "'"
    return raw


def _items(tp: Any, items: list[str]) -> str:
    """A sequence field's items as one YAML flow list, each item quoted for its type."""
    args = typing.get_args(tp)
    item = args[0] if args else str
    return "[" + ",".join(_quoted(item, x.strip(), False) for x in items) + "]"


def normalize(
    cls: type, argv: Sequence[str], aliases: Mapping[str, str] | None = None
) -> list[str]:
    """Rewrite argv into draccus's spelling for `cls` (see the module docstring); `aliases`
    maps an older option name to its field (`{"modes": "methods"}`)."""
    aliases = aliases or {}
    out: list[str] = []
    i, argv = 0, list(argv)
    while i < len(argv):
        tok = argv[i]
        i += 1
        if not tok.startswith("--") or tok in ("--help",):
            out.append(tok)
            continue
        name, eq, value = tok[2:].partition("=")
        name = aliases.get(name, aliases.get(name.replace("-", "_"), name))
        tp, f, optional = _lookup(cls, name)
        if tp is None and "-" in name:
            alt = name.replace("-", "_")
            if _lookup(cls, alt)[0] is not None:
                name = alt
                tp, f, optional = _lookup(cls, name)
        if tp is None:
            out.append(f"--{name}{eq}{value}")
            continue
        if eq:
            if _is_sequence(tp) and not value.startswith("["):
                value = _items(tp, value.split(",")) if value else "[]"
            elif not _is_sequence(tp):
                value = _quoted(tp, value, optional)
            out.append(f"--{name}={value}")
            continue
        following = []
        while i < len(argv) and not argv[i].startswith("--"):
            following.append(argv[i])
            i += 1
        if _is_sequence(tp):
            if len(following) == 1 and following[0].startswith("["):
                out.append(f"--{name}={following[0]}")
            else:
                items = [x for tok in following for x in tok.split(",") if x != ""]
                out.append(f"--{name}={_items(tp, items)}")
        elif following:
            out.append(f"--{name}={_quoted(tp, following[0], optional)}")
            out.extend(following[1:])  # draccus reports them as unrecognized
        elif f is not None and _BARE in f.metadata:
            out.append(f"--{name}={f.metadata[_BARE]}")
        elif tp is bool:
            out.append(f"--{name}=true")
        else:
            out.append(f"--{name}")  # draccus says it expects a value
    return out


def positionals(cls: type, argv: Sequence[str], names: Sequence[str]) -> list[str]:
    """The leading bare tokens of argv as `--name=value` for `names` in order (a sequence
    field takes every one left), so `cmd SRC DST` reads as `cmd --src=SRC --dst=DST`."""
    argv = list(argv)
    lead = 0
    while lead < len(argv) and not argv[lead].startswith("-"):
        lead += 1
    bare, rest = argv[:lead], argv[lead:]
    named: list[str] = []
    for name in names:
        if not bare:
            break
        tp, _, _ = _lookup(cls, name)
        if tp is not None and _is_sequence(tp):
            named += [f"--{name}", *bare]
            bare = []
        else:
            named += [f"--{name}", bare.pop(0)]
    return named + bare + rest


def parse[T](
    cls: type[T],
    argv: Sequence[str] | None,
    *,
    prog: str,
    positional: Sequence[str] = (),
    aliases: Mapping[str, str] | None = None,
) -> T:
    """`cls` from `argv` (and `--config_path=FILE.yaml`), draccus's errors and `--help`;
    `positional` names the fields that leading bare tokens fill (see `positionals`),
    `aliases` older option names of fields (see `normalize`)."""
    import sys

    import draccus
    from draccus.utils import DecodingError

    argv = sys.argv[1:] if argv is None else argv
    if positional:
        argv = positionals(cls, argv, positional)
    try:
        return draccus.parse(cls, args=normalize(cls, argv, aliases), prog=prog)
    except DecodingError as e:  # a value of the wrong type: argparse's exit, not a traceback
        raise usage_error(prog, str(e)) from None


def usage_error(prog: str, message: str) -> SystemExit:
    """What argparse's `error` did: the message on stderr, exit status 2 (raise the result)."""
    import sys

    print(f"usage: {prog} [--help] [--a.b=c ...]\n{prog}: error: {message}", file=sys.stderr)
    return SystemExit(2)
