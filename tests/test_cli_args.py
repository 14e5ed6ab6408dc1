"""The one command-line grammar (`vlash.cli_args`): draccus's `--a.b=c` and `--config_path`,
plus the argparse-era spellings it rewrites for draccus."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from vlash.cli_args import normalize, option, parse


@dataclass(frozen=True)
class Inner:
    rate: float = 1.0
    names: tuple[str, ...] = ()


@dataclass(frozen=True)
class Config:
    quick: bool = False  # small run
    n: int | None = None
    tasks: tuple[str, ...] = ("a", "b")
    delays: tuple[int, ...] | None = None
    mode: Literal["x", "y"] = "x"
    study: int | None = option(None, bare=8, help="chunk size H of the study")
    methods: tuple[str, ...] = option(("m1",), help="valid: m1 m2 m3")
    horizon_delay: int = 2
    inner: Inner = field(default_factory=Inner)


def test_draccus_spelling_is_taken_as_is():
    cfg = parse(Config, ["--n=3", "--tasks=[c,d]", "--mode=y", "--inner.rate=2.5"], prog="t")
    assert (cfg.n, cfg.tasks, cfg.mode, cfg.inner.rate) == (3, ("c", "d"), "y", 2.5)
    assert cfg.quick is False and cfg.study is None and cfg.methods == ("m1",)


def test_argparse_era_spellings_mean_the_same():
    cfg = parse(
        Config,
        ["--quick", "--tasks", "c", "d", "--delays=0,2,4", "--horizon-delay", "5", "--study"],
        prog="t",
    )
    assert cfg.quick is True and cfg.tasks == ("c", "d") and cfg.delays == (0, 2, 4)
    assert cfg.horizon_delay == 5 and cfg.study == 8
    assert parse(Config, ["--study=16", "--inner.names", "p", "q"], prog="t").study == 16
    assert parse(Config, ["--inner.names", "p", "q"], prog="t").inner.names == ("p", "q")
    assert parse(Config, ["--tasks"], prog="t").tasks == ()
    assert parse(Config, ["--quick=false"], prog="t").quick is False


@dataclass(frozen=True)
class Texts:
    task: str = ""
    json: str | None = "x"
    names: tuple[str, ...] = ()


@pytest.mark.parametrize(
    "text", ["yes", "0.10", "pick up: the cube", '{"a": "b"}', "it's", "[1, 2]", "a, b", "~"]
)
def test_a_str_value_is_kept_as_typed(text):
    """draccus reads values as YAML: without the quoting `yes` came back 'True', `0.10`
    '0.1' and `a: b` a dict's repr."""
    cfg = parse(Texts, [f"--task={text}", "--json", text], prog="t")
    assert cfg.task == text and cfg.json == (None if text == "~" else text)
    assert parse(Texts, ["--names", "yes", "0.10"], prog="t").names == ("yes", "0.10")
    assert parse(Texts, ["--names=yes,no"], prog="t").names == ("yes", "no")
    assert parse(Texts, ["--json=null"], prog="t").json is None


def test_normalize_leaves_unknown_options_to_draccus():
    assert normalize(Config, ["--nope", "1", "--n", "2"]) == ["--nope", "1", "--n=2"]


@pytest.mark.parametrize(
    "argv", [["--mode=z"], ["--n=x"], ["--nope=1"], ["--n"], ["--n", "1", "2"]]
)
def test_bad_input_exits_with_status_2_and_says_why(argv, capsys):
    with pytest.raises(SystemExit) as e:
        parse(Config, argv, prog="t")
    assert e.value.code == 2
    assert "error" in capsys.readouterr().err


def test_help_lists_computed_choices(capsys):
    with pytest.raises(SystemExit) as e:
        parse(Config, ["--help"], prog="t")
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "valid: m1 m2 m3" in out and "chunk size H of the study" in out
    assert "{x,y}" in out and "--config_path" in out


def test_config_path_then_overrides(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("n: 7\ntasks: [e]\ninner:\n  rate: 3.0\n")
    cfg = parse(Config, [f"--config_path={path}", "--inner.rate=4"], prog="t")
    assert (cfg.n, cfg.tasks, cfg.inner.rate) == (7, ("e",), 4.0)


@dataclass(frozen=True)
class Files:
    dst: str = ""
    inputs: tuple[str, ...] = ()
    check: bool = False


def test_positional_tokens_fill_named_fields():
    cfg = parse(
        Files, ["out", "a.json", "b.json", "--check"], prog="t", positional=("dst", "inputs")
    )
    assert (cfg.dst, cfg.inputs, cfg.check) == ("out", ("a.json", "b.json"), True)
    cfg = parse(Files, ["--dst=o", "--inputs=a,b"], prog="t", positional=("dst", "inputs"))
    assert (cfg.dst, cfg.inputs) == ("o", ("a", "b"))


def test_aliases_name_older_options(tmp_path):
    cfg = parse(Config, ["--modes", "m2", "m3"], prog="t", aliases={"modes": "methods"})
    assert cfg.methods == ("m2", "m3")
    (tmp_path / "c.yaml").write_text("n: 5\n")
    argv = ["--config", str(tmp_path / "c.yaml")]
    assert parse(Config, argv, prog="t", aliases={"config": "config_path"}).n == 5
