"""`vlash bench manipulation` end to end at tiny size, on the shipped small-VLA checkpoints
and the scripted planner: rows, task means, targets, the plot."""

from __future__ import annotations

import json
import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco is imported
pytest.importorskip("mujoco")

from vlash.bench import manipulation as bench  # noqa: E402
from vlash.sim.manip.tasks import rendering_available  # noqa: E402

ROW_KEYS = {"task", "method", "delay", "q", "success_rate", "ci95", "n", "completion_s"}


def test_grid_rules():
    assert bench.runnable("rtc", 1, 2.0) and bench.runnable("rtc", 1, 1.0)
    # the default K = 5 (the paper's LIBERO setting): K + Δ <= ceil(H / q)
    assert bench.execution_horizon(0) == 5 and bench.execution_horizon(3) == 5
    assert bench.runnable("naive", 1, 3.0) and not bench.runnable("naive", 2, 3.0)
    assert bench.runnable("rtc", 3, 2.0) and not bench.runnable("rtc", 3, 2.0, horizon=12)
    assert bench.runnable("sync", 3, 3.0)  # sync / vlash do not need the chunk to outlast Δ
    assert not bench.runnable("vlash_no_offsets", 1, 1.0, policy="planner")
    # the Kinetix setting, K = max(Δ, 1)
    assert bench.execution_horizon(0, min_k=1) == 1 and bench.execution_horizon(3, min_k=1) == 3
    assert not bench.runnable("rtc", 3, 3.0, horizon=8, min_k=1)  # 3 + 3 > ceil(8 / 3)
    assert bench.runnable("naive", 3, 3.0, horizon=16, min_k=1)
    assert not bench.runnable("naive", 3, 3.0, min_k=4)  # K = 4: 4 + 3 > 6 macro-actions


def test_shipped_checkpoints_load():
    policies = bench.load_policies(bench.SHIPPED_CHECKPOINTS)
    assert policies["offsets"][1] == (0, 1, 2, 3) and policies["plain"][1] == (0,)
    assert policies["offsets"][0].horizon == 16


@pytest.mark.skipif(not rendering_available(), reason="no offscreen GL (EGL)")
def test_bench_manipulation_end_to_end(tmp_path, capsys):
    from vlash.cli import main

    out = tmp_path / "bench"
    rc = main(
        ["bench", "manipulation", "--tasks", "pick_place", "--delays", "1", "--q", "1,2",
         "--n", "2", "--episode-steps", "6", "--out", str(out), "--json", str(tmp_path / "m.json")]
    )  # fmt: skip
    assert rc == 0
    payload = json.loads((tmp_path / "m.json").read_text())
    rows = payload["results"]
    assert all(set(r) >= ROW_KEYS for r in rows)
    small = {(r["method"], r["delay"], r["q"]) for r in rows if r["policy"] == "small_vla"}
    # every method at every point, RTC with quantization included
    assert ("rtc", 1, 1.0) in small and ("rtc", 1, 2.0) in small
    assert ("vlash", 1, 2.0) in small and ("sync", 1, 1.0) in small and len(small) == 12
    planner = {r["method"] for r in rows if r["policy"] == "planner"}
    assert planner == {"sync", "naive", "vlash", "vlash_lag"}
    assert {t["policy"] for t in payload["targets"]} == {"small_vla", "planner"}
    for png in payload["plots"]:
        assert os.path.getsize(png) > 10_000
    assert "target [planner]" in capsys.readouterr().out
