"""vlash.report's JSON writer: strict (a value that is not JSON is an error, never a string)
and portable (no path of the machine that wrote it)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from vlash import report
from vlash.report import jsonable, make_portable, portable, portable_path, write_json

REPO = Path(report.__file__).resolve().parents[2]


def test_numpy_and_paths_are_converted(tmp_path):
    out = tmp_path / "r.json"
    write_json(
        out,
        {
            "f": np.float32(0.5),
            "i": np.int64(3),
            "b": np.bool_(True),
            "a": np.arange(3),
            "p": REPO / "src" / "vlash",
            "t": (1, 2),
            np.int64(7): "numpy key",
        },
    )
    assert json.loads(out.read_text()) == {
        "f": 0.5, "i": 3, "b": True, "a": [0, 1, 2], "p": "src/vlash", "t": [1, 2], "7": "numpy key",
    }  # fmt: skip


@pytest.mark.parametrize(
    ("value", "where"),
    [
        ({"policy": {"_w": [torch.zeros(2)]}}, r"\$\.policy\._w\[0\]: a torch\.Tensor"),
        ({"s": {1, 2}}, r"\$\.s: a builtins\.set"),
        ({"o": [1, object()]}, r"\$\.o\[1\]: a builtins\.object"),
        ({(1, 2): 3}, r"\$: key \(1, 2\)"),
    ],
)
def test_anything_else_is_an_error_naming_where_it_is(tmp_path, value, where):
    out = tmp_path / "r.json"
    with pytest.raises(TypeError, match=where):
        write_json(out, value)
    assert not out.exists()  # nothing half-written


def test_the_engine_bench_describes_its_policy_without_its_weights():
    from vlash.bench.engine import MatmulPolicy

    policy = MatmulPolicy(layers=1, tokens=2, width=4)
    policy.infer({"observation.state": np.zeros((1, policy.dim))})  # builds the cached weights
    assert jsonable(policy.describe()) == {
        "layers": 1, "tokens": 2, "width": 4, "chunk_size": 50, "dim": 6,
    }  # fmt: skip


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        (f"{REPO}/src/vlash/assets/manip", "src/vlash/assets/manip"),
        (f"{REPO}", "."),
        ("/tmp/ci-clone/src/vlash/assets/delays/x", "src/vlash/assets/delays/x"),
        ("/opt/py/lib/python3.12/site-packages/vlash/assets/manip", "src/vlash/assets/manip"),
        ("/tmp/ci-clone/src/vlash/outputs/x", "<tmp>/ci-clone/src/vlash/outputs/x"),
        ("/opt/py/lib/python3.12/site-packages/torch/nn/x.py", "<site-packages>/torch/nn/x.py"),
        ("/home/u/ckpt/run1", "~/ckpt/run1"),
        ("/Users/u/ckpt", "~/ckpt"),
        ("/root/.cache/huggingface", "~/.cache/huggingface"),
        ("/tmp/lra/.venv/bin/python", "<tmp>/lra/.venv/bin/python"),
        ("/tmp/a/../b", "<tmp>/b"),
        ("/data/ckpt/run3/model", "<abs>/run3/model"),
        ("/", "/"),
        ("relative/path", "relative/path"),
    ],
)
def test_portable_path_rule(path, expected, monkeypatch):
    monkeypatch.chdir("/")  # the current directory is no base when it is /
    assert portable_path(path) == expected


def test_the_current_directory_is_a_base(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert portable_path(str(tmp_path / "outputs" / "demo")) == "outputs/demo"
    monkeypatch.chdir(tempfile.gettempdir())  # a temp root says nothing: not a base
    assert portable_path(os.path.join(tempfile.gettempdir(), "x", "y")) == "<tmp>/x/y"


def test_paths_inside_text_are_rewritten_and_the_rest_is_not(monkeypatch):
    monkeypatch.chdir("/")
    assert portable("records in /tmp/run/a/b.") == "records in <tmp>/run/a/b."
    assert portable("SmolVLA (/tmp/x/policy), 6-D") == "SmolVLA (<tmp>/x/policy), 6-D"
    assert portable("PATH=/home/u/bin:/tmp/t/bin") == "PATH=~/bin:<tmp>/t/bin"
    for text in ("10 /s", "ms/tick", "1/2/3", "https://host/a/b", "a / b", "s3://bucket/x/y"):
        assert portable(text) == text


def test_make_portable_rewrites_only_the_paths_keeping_the_layout(tmp_path, monkeypatch):
    monkeypatch.chdir("/")
    f = tmp_path / "r.json"
    f.write_text('{\n "a": "/tmp/q/r",\n "n": 1.50,\n "k": ["x", "/home/u/d/e"]\n}\n')
    assert make_portable(f)
    assert f.read_text() == '{\n "a": "<tmp>/q/r",\n "n": 1.50,\n "k": ["x", "~/d/e"]\n}\n'
    assert not make_portable(f)  # idempotent
    lines = tmp_path / "r.jsonl"
    lines.write_text('{"p": "/tmp/a/b"}\n{"p": "c"}\n')
    assert report.main(["portable", str(lines)]) == 0
    assert lines.read_text() == '{"p": "<tmp>/a/b"}\n{"p": "c"}\n'
