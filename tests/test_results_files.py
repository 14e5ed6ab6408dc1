"""Every results file in docs/results/ holds numbers and plain strings: no stringified tensor
or array (a value the writer should have refused, vlash.report.write_json) and no path of the
machine that wrote it (`python -m vlash.report portable FILE...` fixes those)."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
FILES = sorted([*RESULTS.glob("*.json"), *RESULTS.glob("*.jsonl")])
# what str() of an object that is not JSON looks like
STRINGIFIED = re.compile(
    r"\b(tensor|array|Parameter|ndarray|device|dtype)\(|<[\w.]+ object|object at 0x|<class '"
)
# a path of the writing machine, whole or inside a sentence
MACHINE_PATH = re.compile(
    r"(?:^|[\s=:(\[,'\"])/(work|tmp|home|root|Users|var/folders)/|site-packages"
)


def strings(o: Any, where: str = "$") -> Iterator[tuple[str, str]]:
    if isinstance(o, dict):
        for k, v in o.items():
            yield f"{where} (key)", str(k)
            yield from strings(v, f"{where}.{k}")
    elif isinstance(o, list):
        for i, v in enumerate(o):
            yield from strings(v, f"{where}[{i}]")
    elif isinstance(o, str):
        yield where, o


def documents(file: Path) -> list[Any]:
    text = file.read_text()
    if file.suffix == ".jsonl":
        return [json.loads(line) for line in text.splitlines() if line.strip()]
    return [json.loads(text)]


def test_there_are_results_files():
    assert len(FILES) > 10


@pytest.mark.parametrize("file", FILES, ids=lambda f: f.name)
def test_a_results_file_holds_no_stringified_object_and_no_machine_path(file):
    bad = [
        f"{where}: {s[:80]!r}"
        for doc in documents(file)
        for where, s in strings(doc)
        if STRINGIFIED.search(s) or MACHINE_PATH.search(s)
    ]
    assert not bad, f"{file.name}:\n" + "\n".join(bad[:10])


@pytest.mark.parametrize(
    "text",
    ["tensor([[0.1, 0.2]])", "array([1, 2])", "<foo.Bar object at 0x7f>", "/tmp/x/y",
     "/work/main/src", "raw records in /home/u/run", "/x/lib/site-packages/torch"],
)  # fmt: skip
def test_the_check_catches(text):
    assert STRINGIFIED.search(text) or MACHINE_PATH.search(text)


@pytest.mark.parametrize("text", ["<tmp>/lra/harness.py", "src/vlash/assets/manip", "ms/tick"])
def test_the_check_passes(text):
    assert not (STRINGIFIED.search(text) or MACHINE_PATH.search(text))
