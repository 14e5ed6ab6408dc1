"""`python -m vlash.bench.rollforward_error` at tiny size: the JSON's shape, and the measured
mechanism it reports on the dynamics suite with absolute targets (the last target is further
from the lagging servo than the lag model, the velocity half is never predicted)."""

import json

from vlash.bench import rollforward_error


def test_rollforward_error_cli_writes_per_dim_errors(tmp_path, capsys):
    out = tmp_path / "rf.json"
    argv = ["--tasks", "goalie", "--episodes", "4", "--delays", "1", "2", "--json", str(out)]
    assert rollforward_error.main(argv) == 0
    data = json.loads(out.read_text())
    (row,) = data["results"]
    assert data["state_dims"] == ["q1", "q2", "q1_dot", "q2_dot"] and row["task"] == "goalie"
    assert all(0 < g < 1 for g in row["gain"])  # the servos lag
    e1 = row["errors"]["1"]
    assert e1["none"] == [1.0, 1.0, 1.0, 1.0]
    assert all(s > f for s, f in zip(e1["space"][:2], e1["fitted"][:2], strict=True))
    assert e1["space"][2:] == [1.0, 1.0]  # q̇ kept as observed
    assert "fitted gain" in capsys.readouterr().out
