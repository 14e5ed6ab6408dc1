"""`vlash bench manipulation merge`: runs of one grid split by methods or tasks joined into one
results file, on tiny synthetic payloads (no MuJoCo), and the shipped merged files re-derived
from their own rows."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from vlash.bench import manipulation as bench

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"


def _row(policy: str, task: str, method: str, delay: int, q: float) -> dict:
    rate = ((len(method) + 3 * delay + int(2 * q)) % 5) / 4
    ticks = 40.0 + 10 * delay - 5 * q if rate else float("nan")
    m = bench.METHODS[method]
    return {
        "task": task, "policy": policy, "method": method, "mode": m.mode,
        "variant": m.variant, "delay": delay, "q": q, "K": 5, "n": 4,
        "success_rate": rate, "ci95": 0.1, "completion_ticks": ticks,
        "completion_s": ticks / 20, "wall_s": 1.0, "per_set": [rate, rate],
    }  # fmt: skip


def _run(tasks, methods, *, policy="small_vla", delays=(0, 1, 2), qs=(1.0, 2.0), seed=1000,
         wall=10.0, ckpt="sets/seed0") -> dict:  # fmt: skip
    rows = [
        _row(policy, t, m, d, q)
        for t in tasks
        for m in methods
        for d in delays
        for q in qs
        if bench.runnable(m, d, q, policy=policy)
    ]
    return {
        "benchmark": "manipulation",
        "command": f"vlash bench manipulation --methods {','.join(methods)}",
        "checkpoints": [ckpt],
        "grid": {
            "tasks": {policy: list(tasks)},
            "methods": list(methods),
            "delays": list(delays),
            "q": list(qs),
            "n": 4,
            "checkpoint_sets": 2,
            "horizon": 16,
            "K": "max(delay, 5)",
            "fps": 20,
            "seed": seed,
        },  # fmt: skip
        "results": rows,
        "task_means": bench.task_mean_rows(rows),
        "targets": bench.policy_targets(rows, bench.task_mean_rows(rows), (policy,)),
        "training": None,
        "plots": ["outputs/x.png"],
        "wall_s": wall,
        "machine": {"cpu_count": 2},
    }


def _same(a, b) -> bool:  # NaN-aware equality of JSON values
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_merge_equals_one_run_of_the_whole_grid():
    plain = ("sync", "naive", "rtc")
    offsets = ("vlash", "vlash_no_offsets", "vlash_lag")
    a = _run(("pick_place",), plain, wall=30.0)
    b = _run(("pick_place",), offsets, wall=12.5, ckpt="sets/seed1")
    whole = _run(("pick_place",), plain + offsets)
    merged = bench.merge([a, b], ["a.json", "b.json"])
    assert _same(merged["results"], whole["results"])
    assert _same(merged["task_means"], whole["task_means"])
    assert _same(merged["targets"], whole["targets"])
    assert merged["checkpoints"] == ["sets/seed0", "sets/seed1"]
    assert merged["wall_s"] == 42.5 and merged["machine"] == {"cpu_count": 2}
    assert merged["plots"] == []
    # every input's own fields but its rows kept under runs
    assert [r["file"] for r in merged["runs"]] == ["a.json", "b.json"]
    assert merged["runs"][1]["grid"] == b["grid"] and merged["runs"][1]["command"] == b["command"]
    assert all(k not in run for run in merged["runs"] for k in ("results", "task_means", "targets"))


def test_merge_by_task_recomputes_the_task_means():
    a = _run(("pick_place",), ("sync", "vlash"), qs=(1.0,))
    b = _run(("stack", "sort"), ("sync", "vlash"), qs=(1.0,))
    merged = bench.merge([a, b], ["pp.json", "ss.json"])
    mean = next(r for r in merged["task_means"] if r["method"] == "sync" and r["delay"] == 0)
    rows = [r for r in merged["results"] if r["method"] == "sync" and r["delay"] == 0]
    assert mean["tasks"] == 3 and mean["n"] == 12
    assert math.isclose(mean["success_rate"], sum(r["success_rate"] for r in rows) / 3)
    first = merged["targets"][0]
    assert first["target"].startswith("vlash Δ=2") and first["policy"] == "small_vla"


def test_merge_refuses_a_point_twice_and_unlike_grids():
    a = _run(("pick_place",), ("sync", "naive"))
    with pytest.raises(ValueError, match="in two inputs"):
        bench.merge([a, _run(("pick_place",), ("naive",))], ["a", "b"])
    with pytest.raises(ValueError, match="grid seed"):
        bench.merge([a, _run(("pick_place",), ("vlash",), seed=7)], ["a", "b"])
    merged_file = {k: v for k, v in a.items() if k != "grid"}
    with pytest.raises(ValueError, match="no grid"):
        bench.merge([merged_file], ["merged.json"])


def test_merge_command_writes_json_and_plot(tmp_path, capsys):
    files = []
    for i, methods in enumerate((("sync", "naive"), ("vlash",))):
        f = tmp_path / f"run{i}.json"
        f.write_text(json.dumps(_run(("pick_place",), methods, qs=(1.0,))))
        files.append(str(f))
    out = tmp_path / "merged.json"
    assert bench.main(["merge", *files, "--out", str(out)]) == 0
    merged = json.loads(out.read_text())
    assert [Path(x).name for x in merged["plots"]] == ["merged.png"]  # beside --out
    assert (tmp_path / "merged.png").stat().st_size > 1000
    assert len(merged["runs"]) == 2 and "rows from 2 runs" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # a duplicate point is an argparse error
        bench.main(["merge", files[0], files[0], "--out", str(out), "--no-plot"])


@pytest.mark.parametrize(
    ("name", "grids"),
    [
        ("bench_manipulation_small_vla.json", "merged_from"),
        ("bench_manipulation_smolvla.json", "grids"),
    ],
)
def test_shipped_merged_files_rederive(name, grids):
    """The shipped merged files predate `merge` (their four / three source runs are not kept).
    Split back into one payload per recorded grid, in order, `merge` gives back their rows,
    task means and targets exactly."""
    shipped = json.loads((RESULTS / name).read_text())
    runs = []
    for grid in shipped[grids]:
        rows = [
            r
            for r in shipped["results"]
            if r["task"] in grid["tasks"][r["policy"]]
            and r["method"] in grid["methods"]
            and r["delay"] in grid["delays"]
            and r["q"] in grid["q"]
        ]
        runs.append({"grid": grid, "results": rows})
    assert sum(len(r["results"]) for r in runs) == len(shipped["results"])
    merged = bench.merge(runs, [f"run{i}" for i in range(len(runs))])
    for k in ("results", "task_means", "targets"):
        assert _same(merged[k], shipped[k]), k
