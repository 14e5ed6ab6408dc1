"""`vlash.bench.methods_report`: the equal-terms tables of a study JSON, and the merge of one
run per chunk size (the page's agreement with the shipped JSON: tests/bench/test_doc_tables.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vlash.bench import methods_report

ROOT = Path(__file__).resolve().parents[2]


def test_report_marks_the_best_non_sync_method_per_delay():
    row = dict(
        suite="dynamics",
        action_kind="delta",
        observation="symbolic",
        latency_model="fixed",
        chunk=8,
    )
    results = [
        {
            **row,
            "task": "mean",
            "method": m,
            "delay": d,
            "horizon": 2,  # K = max(Δ, 1) at the column Δ = 2 (sync runs it at Δ = 0)
            "success_rate": s,
            "ci95": 0.01,
            "training_seeds": [0, 1, 2],
        }
        for m, d, s in [("sync", 0, 0.99), ("naive", 2, 0.4), ("a2c2", 2, 0.8)]
    ]
    payload = {
        "results": results,
        "config": {"methods": ["sync", "naive", "a2c2"], "delays": [2], "tasks": ["goalie"]},
        "methods": {
            "sync": {"mode": "sync"},
            "naive": {"mode": "naive"},
            "a2c2": {"mode": "naive"},
        },
    }
    text = methods_report.tables(payload)
    assert "| a2c2 | **80.0 ±1.0** |" in text
    assert "| naive | 40.0 ±1.0 |" in text
    assert "| sync | 99.0 ±1.0 |" in text  # the upper bound, never marked


def _payload(chunk: int, delays: list[int]) -> dict:
    row = dict(suite="dynamics", action_kind="delta", observation="symbolic", chunk=chunk)
    row["latency_model"] = "fixed"
    results = [
        {**row, "task": "mean", "method": "naive", "delay": d, "horizon": max(d, 1)}
        | {"success_rate": 0.5, "ci95": 0.1, "training_seeds": [0, 1, 2]}
        for d in delays
    ]
    return {
        "results": results,
        "config": {"methods": ["naive"], "delays": delays, "tasks": ["goalie"]},
        "methods": {"naive": {"mode": "naive"}},
        "corrector_ms_p50": None,
    }


def test_merge_joins_one_run_per_chunk_size_and_refuses_a_point_twice(tmp_path, capsys):
    a, b = _payload(8, [0, 2]), _payload(16, [0, 8])
    merged = methods_report.merge([a, b], ["h8.json", "h16.json"])
    assert len(merged["results"]) == 4 and merged["config"]["delays"] == [0, 2, 8]
    assert [r["file"] for r in merged["runs"]] == ["h8.json", "h16.json"]
    text = methods_report.tables(merged)
    assert text.index("H = 8") < text.index("H = 16")
    h16 = text[text.index("H = 16") :]
    assert "| method | Δ=0 | Δ=8 |" in h16  # each table its own delays
    with pytest.raises(ValueError, match="in two inputs"):
        methods_report.merge([a, a], ["x", "y"])
    for i, pl in enumerate((a, b)):
        (tmp_path / f"{i}.json").write_text(json.dumps(pl))
    out = tmp_path / "m.json"
    argv = ["merge", str(tmp_path / "0.json"), str(tmp_path / "1.json"), "--out", str(out)]
    assert methods_report.main(argv) == 0
    assert json.loads(out.read_text())["results"] == merged["results"]
    assert methods_report.main([str(out)]) == 0
    assert capsys.readouterr().out.endswith(text)


def test_the_d_max_sweep_has_its_own_table_and_the_study_d_max_is_the_benchs():
    from vlash.bench.delays import STUDY

    assert {h: c["max_offset"] for h, c in STUDY["chunks"].items()} == methods_report.STUDY_D_MAX
    pl = _payload(16, [0, 4])
    for r in pl["results"]:
        r["checkpoint"] = "plain"
    sweep = [
        {**pl["results"][0], "task": "goalie", "method": "vlash", "checkpoint": "offsets"}
        | {"delay": d}
        | {"horizon": max(d, 1), "success_rate": s, "d_max": dm}
        for dm, d, s in [(4, 0, 0.9), (4, 4, 0.3), (12, 0, 0.6), (12, 4, 0.5)]
    ]
    old = {**sweep[0], "d_max": None, "success_rate": 0.7}  # a row from before d_max was kept
    means = [{**r, "task": "mean"} for r in (*sweep, old)]  # the main tables read the means
    for r in (*sweep, old):
        r["n"] = 256
    pl["results"] += [*sweep, old, *means]
    pl["config"]["methods"].append("vlash")
    pl["methods"]["vlash"] = {"mode": "vlash"}
    text = methods_report.tables(pl)
    main = text[: text.index("d_max sweep")]
    assert "| vlash | **70.0 ±10.0** | - |" in main  # the study's d_max (8 at H = 16) only
    assert "| goalie | vlash | 4 | 90.0 ±10.0 | 30.0 ±10.0 |" in text
    assert "| goalie | vlash | 8 | 70.0 ±10.0 | - |" in text
    assert "| goalie | vlash | 12 | 60.0 ±10.0 | 50.0 ±10.0 |" in text
    merged = methods_report.merge([pl], ["x"])  # sweep rows and old rows are distinct points
    assert len(merged["results"]) == len(pl["results"])
