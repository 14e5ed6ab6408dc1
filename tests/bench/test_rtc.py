"""`vlash bench rtc` on tiny pi0 / pi0.5 / SmolVLA (CPU): every method timed, every field written."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("transformers")
from vlash import cli  # noqa: E402
from vlash.bench import rtc  # noqa: E402


def test_bench_rtc_writes_every_field(tmp_path, capsys):
    path = tmp_path / "rtc.json"
    assert cli.main(["bench", "rtc", "--calls", "1", "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    assert set(r["models"]) == {"pi0", "pi05", "smolvla"}
    for m in r["models"].values():
        assert set(m["latency"]) == set(rtc.METHODS)
        assert all(v["p50_ms"] > 0 for v in m["latency"].values())
        assert m["over_sync_p50"]["sync"] == 1.0 and m["exact_over_lerobot_p50"] > 0
        # guidance pulls the frozen prefix toward the previous chunk, plain sampling does not
        err = m["prefix_abs_err"]
        assert max(err["exact_soft"], err["exact_hard"], err["lerobot"]) < err["sync"]
    assert "exact/lerobot" in capsys.readouterr().out


def test_models_option_takes_the_comma_list_and_rejects_unknown_names(capsys):
    cfg, path = rtc.parse_args(["--models", "pi0,smolvla", "--execution-horizon", "10"])
    assert (cfg.models, cfg.execution_horizon, cfg.device) == (("pi0", "smolvla"), 10, "cpu")
    assert path is None
    with pytest.raises(SystemExit) as e:
        rtc.parse_args(["--models", "pi0,bogus"])
    assert e.value.code == 2 and "bogus" in capsys.readouterr().err
