"""`python -m vlash.evaluate.calibration --env`: calibration on a rollout of step commands
instead of a dataset, on LeRobot's PushT (gym-pusht, the envs extra; skipped without it).
The run docs/own-env.md quotes is `docs/results/calibration_pusht.json`: rerun, it is the
same."""

import json
from pathlib import Path

import pytest

pytest.importorskip("gym_pusht")

from vlash.evaluate import calibration  # noqa: E402

SHIPPED = Path(__file__).resolve().parents[2] / "docs" / "results" / "calibration_pusht.json"


def test_pusht_rollout_calibration_reproduces_the_shipped_results(tmp_path):
    out = tmp_path / "cal.json"
    # the command in docs/own-env.md
    argv = ["--env", "gym_pusht/PushT-v0",
            "--env-kwargs", '{"obs_type": "environment_state_agent_pos"}',
            "--kinds", "absolute,absolute", "--low", "0", "--high", "512",
            "--command-range", "100", "400", "--steps", "300", "--hold", "10",
            "--delays", "1", "2", "4", "--json", str(out)]  # fmt: skip
    assert calibration.main(argv) == 0
    got, shipped = json.loads(out.read_text()), json.loads(SHIPPED.read_text())
    assert got["env"] == shipped["env"] and got["env"]["steps"] == 300
    for a, b in zip(got["rows"], shipped["rows"], strict=True):
        assert a["best"] == b["best"] == "fitted"
        for k in ("none", "space", "fitted"):
            assert a[k] == pytest.approx(b[k], rel=1e-3)
    assert got["gain"] == pytest.approx(shipped["gain"], rel=1e-3)
    assert got["rows"][0]["space"] > 1.0 > got["rows"][2]["space"]  # the PD lags: Δ=1 worse


def test_env_needs_kinds_and_a_command_range():
    with pytest.raises(SystemExit):
        calibration.main(["--env", "gym_pusht/PushT-v0"])
    with pytest.raises(SystemExit):
        calibration.main(["--env", "gym_pusht/PushT-v0", "--kinds", "absolute,absolute"])


@pytest.mark.parametrize("argv", [[], ["--repo_id=a/b", "--env=gym_pusht/PushT-v0"]])
def test_exactly_one_of_a_dataset_or_an_env(argv, capsys):
    with pytest.raises(SystemExit) as e:
        calibration.main(argv)
    assert e.value.code == 2 and "exactly one of --repo_id" in capsys.readouterr().err


def test_import_is_repeatable_and_env_kwargs_is_json():
    from vlash.cli_args import parse

    argv = ["--env", "x", "--import", "a", "--import=b", "--env-kwargs", '{"obs_type": "s"}']
    cfg = parse(calibration.CalibrationConfig, calibration._merge_imports(argv), prog="t")
    assert cfg.imports == ("a", "b") and cfg.env_kwargs == {"obs_type": "s"}
