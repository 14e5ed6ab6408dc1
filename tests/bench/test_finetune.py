import json

from vlash.bench import finetune


def test_pi0_shaped_token_counts():
    cfg = finetune.pi0_shaped(32, 1, 2, "packed")
    assert cfg.prefix_len == 600 and cfg.branch_len == 50


def test_bench_runs_and_writes_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = finetune.main(
        [
            "--json",
            str(out),
            "--width",
            "16",
            "--depth",
            "1",
            "--repeats",
            "1",
            "--table",
            "1",
            "--max-offset",
            "1",
            "--batch",
            "1",
        ]
    )
    assert rc == 0
    res = json.loads(out.read_text())
    assert set(res["speedup_by_dmax"]) == {"1"}
    row = res["rows"][0]
    assert row["effective_batch"] == 2
    assert row["standard_tokens_per_step"] == 2 * 650 and row["shared_tokens_per_step"] == 700
    assert res["speedup"] == row["standard_ms"] / row["shared_ms"] > 0
    assert "speedup at Dmax=1" in capsys.readouterr().out
