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
    assert len(bench.SHIPPED_CHECKPOINT_SETS) == 2  # training seeds 0 and 1
    for root in bench.SHIPPED_CHECKPOINT_SETS:
        policies = bench.load_policies(root)
        assert policies["offsets"][1] == (0, 1, 2, 3) and policies["plain"][1] == (0,)
        assert policies["offsets"][0].horizon == 16


def test_pool_counts_every_episode():
    def row(rate, n, ticks):
        return {"success_rate": rate, "n": n, "completion_ticks": ticks,
                "completion_s": ticks / 20, "wall_s": 1.0, "ci95": 0.0}  # fmt: skip

    # 1 of 4 and 3 of 4 -> 4 of 8; completion weighted by the successes: (40 + 3 * 60) / 4
    pooled = bench.pool([row(0.25, 4, 40.0), row(0.75, 4, 60.0)], fps=20.0)
    assert pooled["n"] == 8 and pooled["success_rate"] == 0.5
    assert pooled["completion_ticks"] == 55.0 and pooled["completion_s"] == 55.0 / 20
    assert pooled["per_set"] == [0.25, 0.75] and pooled["ci95"] > 0
    none = bench.pool([row(0.0, 4, float("nan")), row(0.0, 4, float("nan"))], fps=20.0)
    assert none["success_rate"] == 0.0 and none["completion_s"] != none["completion_s"]  # nan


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
    assert payload["command"].startswith("vlash bench manipulation --tasks pick_place --delays 1")
    rows = payload["results"]
    assert all(set(r) >= ROW_KEYS for r in rows)
    small = {(r["method"], r["delay"], r["q"]) for r in rows if r["policy"] == "small_vla"}
    # every method at every point, RTC with quantization included
    assert ("rtc", 1, 1.0) in small and ("rtc", 1, 2.0) in small
    assert ("vlash", 1, 2.0) in small and ("sync", 1, 1.0) in small and len(small) == 12
    # both shipped checkpoint sets (training seeds) ran every small-VLA point, pooled
    assert payload["grid"]["checkpoint_sets"] == 2 and len(payload["checkpoints"]) == 2
    for r in rows:
        sets = 2 if r["policy"] == "small_vla" else 1
        assert len(r["per_set"]) == sets and r["n"] == 2 * sets
    planner = {r["method"] for r in rows if r["policy"] == "planner"}
    assert planner == {"sync", "naive", "vlash", "vlash_lag"}
    assert {t["policy"] for t in payload["targets"]} == {"small_vla", "planner"}
    for png in payload["plots"]:  # written portable (`<tmp>/...`): look beside --out
        assert os.path.getsize(out / os.path.basename(png)) > 10_000
    assert "target [planner]" in capsys.readouterr().out


@pytest.mark.skipif(not rendering_available(), reason="no offscreen GL (EGL)")
def test_bench_manipulation_train_end_to_end(tmp_path):
    """--train at tiny size: demos recorded, the small VLA's encoder pre-trained and the
    untrained SmolVLA written, both variants of both policies trained per training seed
    through the trainer, then the sweep runs on what it trained."""
    from vlash.cli import main

    out = tmp_path / "bench"
    rc = main(
        ["bench", "manipulation", "--train", "--episodes", "1", "--steps", "2",
         "--encoder-steps", "2", "--encoder-envs", "2", "--train-seeds", "0,1",
         "--tasks", "pick_place", "--policies", "small_vla,smolvla", "--methods", "sync,rtc,vlash",
         "--delays", "1", "--q", "1", "--n", "2", "--episode-steps", "6", "--out", str(out),
         "--json", str(tmp_path / "m.json")]
    )  # fmt: skip
    assert rc == 0
    payload = json.loads((tmp_path / "m.json").read_text())
    sets = [c.split("/")[-2:] for c in payload["checkpoints"]]  # paths written portable
    assert sets == [["checkpoints", f"seed{t}"] for t in (0, 1)]
    runs = {f"seed{t}/{p}-{v}" for t in (0, 1) for p in bench.LEARNED for v in bench.VARIANTS}
    assert set(payload["training"]) >= runs
    assert all(payload["training"][r]["steps"] == 2 for r in runs)
    assert (out / "encoder.safetensors").exists()
    assert (out / "smolvla_base" / "config.json").exists()
    rows = payload["results"]
    assert {(r["policy"], r["method"]) for r in rows} == {
        (p, m) for p in bench.LEARNED for m in ("sync", "rtc", "vlash")
    }
    assert all(len(r["per_set"]) == 2 for r in rows)
    assert {t["policy"] for t in payload["targets"]} == set(bench.LEARNED)


def test_smolvla_needs_trained_checkpoints(tmp_path):
    """No SmolVLA ships: asking for it without --train or --checkpoints names the fix."""
    with pytest.raises(FileNotFoundError, match="--train --policies smolvla"):
        bench.load_policies(bench.SHIPPED_CHECKPOINT_SETS[0], policy="smolvla")


@pytest.mark.skipif(not rendering_available(), reason="no offscreen GL (EGL)")
def test_bench_manipulation_quick_grid(tmp_path):
    """--quick's grid (short episodes here): 8 episodes a point for both policies, the small
    VLA's split over the two shipped checkpoint sets, the small VLA on pick_place only."""
    from vlash.cli import main

    rc = main(
        ["bench", "manipulation", "--quick", "--episode-steps", "4", "--methods", "sync,vlash",
         "--out", str(tmp_path / "bench"), "--json", str(tmp_path / "q.json")]
    )  # fmt: skip
    assert rc == 0
    payload = json.loads((tmp_path / "q.json").read_text())
    rows = payload["results"]
    small = [r for r in rows if r["policy"] == "small_vla"]
    assert {r["task"] for r in small} == {"pick_place"}
    assert {(r["delay"], r["q"]) for r in small} == {(0, 1.0), (0, 2.0), (2, 1.0), (2, 2.0)}
    assert all(r["n"] == 8 and len(r["per_set"]) == 2 for r in small)
    planner = [r for r in rows if r["policy"] == "planner"]
    assert {r["task"] for r in planner} == set(bench.TASKS)
    assert all(r["n"] == 8 and len(r["per_set"]) == 1 for r in planner)
