"""`vlash bench serve`: the pieces that do not need a LeRobot venv (fast)."""

from __future__ import annotations

import json
from pathlib import Path

from vlash.bench import serve as bench
from vlash.runtime.server import PolicyServer
from vlash.serve import command

SHIPPED = "docs/results/bench_serve.json"


def test_malformed_messages_all_get_error_replies_and_the_server_serves_on(tmp_path):
    ckpt = bench.build_checkpoint(tmp_path / "ckpt")
    policy, meta = command.load(command.ServePolicyConfig(path=str(ckpt), num_threads=1))
    srv = PolicyServer(policy, meta).start()
    try:
        sent, replies = bench.malformed_messages(srv.port, 40)
        assert (sent, replies) == (40, 40)
        load = bench.load_test(srv.port, 2, 2)
        assert load["clients"] == 2 and load["errors"] == 0 and load["p99_ms"] > 0
        att = bench.attack(srv.port, 0.5, slow=60, hold_s=1.0)
        assert att["good_client_errors"] == 0 and att["good_client_p99_ratio"] is not None
        assert min(att["good_client_requests"]) > 0
        # past the 32 that may be opening from one address, refused at accept
        assert att["slow_cut_by_server"] >= 60 - 32
    finally:
        srv.stop()


def test_lerobot_figures_from_the_anchor_results_are_labelled():
    out = bench.lerobot_from_results()
    assert out["measured_in_this_run"] is False
    if "obs_to_action_p50_ms" in out:
        keys = {"obs_to_action_p99_ms", "overhead_p50_ms", "ticks_executed_frac", "bytes_per_obs"}
        assert keys <= set(out) and "NOT measured" in out["notes"]


def test_plot_draws_the_shipped_json(tmp_path):
    payload = json.loads((Path(__file__).resolve().parents[2] / SHIPPED).read_text())
    out = bench.plot(payload, tmp_path / "s.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    # the stand-in's payload (one camera, no `by_camera`, LeRobot not measured) draws too
    one = {
        "vlash": payload["vlash"],
        "lerobot": payload["lerobot"] | {"measured_in_this_run": False},
    }
    assert bench.plot(one, tmp_path / "one.png").stat().st_size > 10_000
