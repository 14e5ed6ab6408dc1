import json

from vlash.sim import delay_sweep


def test_expert_ceilings_show_the_misalignment_that_vlash_removes(tmp_path):
    """reach_jump with delta actions: skipping the stale prefix (naive) leaves the arm
    off its plan and fails at Δ = 4, while rolling the state forward (vlash) keeps the
    expert near its synchronous success."""
    row = delay_sweep.sweep("reach_jump", "delta", 64, seed=0, delays=(4,), disturbance=0.25)
    assert set(row) == {"sync1", "sync4", "naive4", "state4", "vlash4"}
    assert row["naive4"] < 0.1
    assert row["vlash4"] > 0.9 and row["sync4"] - row["vlash4"] < 0.1


def test_cli_writes_a_row_per_task_and_the_mean(tmp_path, capsys):
    out = tmp_path / "e.json"
    args = ["--num-envs", "8", "--tasks", "goalie", "catch", "--kinds", "delta"]
    assert delay_sweep.main([*args, "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["results"]
    assert [r["task"] for r in rows] == ["goalie", "catch", "mean"]
    assert rows[2]["naive4"] == (rows[0]["naive4"] + rows[1]["naive4"]) / 2
    assert "mean" in capsys.readouterr().out
