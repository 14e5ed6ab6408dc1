"""Every measured table on the docs pages and in the README is rendered from its results file:
the shipped pages must equal a fresh render, and the check must catch a drifted number, a
hand-typed table of decimals and broken markers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from vlash.bench import doc_tables

ROOT = Path(__file__).resolve().parents[2]


def test_every_page_agrees_with_its_results_files():
    assert doc_tables.check(ROOT) == []


def test_every_registered_renderer_reads_only_shipped_files():
    shipped = {p.name for p in (ROOT / "docs" / "results").iterdir()}
    for table in doc_tables.registry().values():
        assert set(table.sources) <= shipped, table.name


def _copy_docs(tmp_path: Path) -> Path:
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    return tmp_path


def test_a_changed_number_in_a_results_file_fails_the_check(tmp_path):
    root = _copy_docs(tmp_path)
    path = root / "docs" / "results" / "bench_methods.json"
    payload = json.loads(path.read_text())
    row = next(r for r in payload["results"] if r["task"] == "mean" and r["method"] == "naive")
    row["success_rate"] = 0.123456
    path.write_text(json.dumps(payload))
    problems = doc_tables.check(root)
    assert any("methods.md" in p and "methods_study" in p for p in problems), problems
    # and the writer brings the page back into agreement
    page = root / "docs" / "benchmarks" / "methods.md"
    page.write_text(doc_tables.update(page.read_text(), root / "docs" / "results"))
    assert "12.3 ±" in page.read_text()
    assert not any("methods.md" in p for p in doc_tables.check(root))


def test_a_hand_edited_table_fails_the_check(tmp_path):
    root = _copy_docs(tmp_path)
    page = root / "docs" / "benchmarks" / "methods.md"
    text = page.read_text()
    body = text.split("<!-- table:methods_study -->", 1)[1]
    first_cell = body.split("| sync | ", 1)[1].split(" ", 1)[0]
    page.write_text(text.replace(f"| sync | {first_cell}", "| sync | 99.9", 1))
    assert any("methods_study" in p for p in doc_tables.check(root))


def test_hand_typed_tables_of_decimals_are_found_outside_markers_only():
    text = (
        "| a | b |\n|---|---|\n| x | 0.5 |\n| y | 1.25 |\n\n"
        "| names | only |\n|---|---|\n| 3 | v2 |\n\n"
        "```\n| 0.5 | in code |\n```\n"
        "<!-- table:demo -->\n| m | 0.7 |\n<!-- /table:demo -->\n"
    )
    assert doc_tables.hand_typed_tables(text) == [1]


@pytest.mark.parametrize(
    "text, message",
    [
        ("<!-- table:a -->\nx\n", "never closed"),
        ("<!-- /table:a -->\n", "closes no open"),
        (
            "<!-- table:a -->\n<!-- table:b -->\n<!-- /table:b -->\n<!-- /table:a -->\n",
            "opens inside",
        ),
    ],
)
def test_broken_markers_are_errors(text, message):
    with pytest.raises(ValueError, match=message):
        doc_tables.blocks(text)


def test_an_unknown_table_name_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="no table renderer named 'nope'"):
        doc_tables.update("<!-- table:nope -->\n<!-- /table:nope -->\n", tmp_path)


def test_the_cli_check_exits_1_on_a_difference_and_the_writer_fixes_it(tmp_path, capsys):
    from vlash.bench.doc_tables.__main__ import main

    root = _copy_docs(tmp_path)
    page = root / "docs" / "benchmarks" / "methods.md"
    good = page.read_text()
    page.write_text(good.replace("| naive |", "| naive | 1.0 |", 1))
    assert main(["--check", "--root", str(root)]) == 1
    assert "methods_study" in capsys.readouterr().err
    main(["--root", str(root)])
    assert page.read_text() == good
    assert not any("methods.md" in p for p in doc_tables.check(root))
