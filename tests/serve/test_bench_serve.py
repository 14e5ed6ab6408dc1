"""`vlash bench serve`: the pieces that do not need a LeRobot venv (fast)."""

from __future__ import annotations

from vlash.bench import serve as bench
from vlash.runtime.server import PolicyServer
from vlash.serve import command


def test_malformed_messages_all_get_error_replies_and_the_server_serves_on(tmp_path):
    ckpt = bench.build_checkpoint(tmp_path / "ckpt")
    policy, meta = command.load(command.ServePolicyConfig(path=str(ckpt), num_threads=1))
    srv = PolicyServer(policy, meta).start()
    try:
        sent, replies = bench.malformed_messages(srv.port, 40)
        assert (sent, replies) == (40, 40)
        load = bench.load_test(srv.port, 2, 2)
        assert load["clients"] == 2 and load["errors"] == 0 and load["p99_ms"] > 0
    finally:
        srv.stop()


def test_lerobot_figures_from_the_anchor_results_are_labelled():
    out = bench.lerobot_from_results()
    assert out["measured_in_this_run"] is False
    if "obs_to_action_p50_ms" in out:
        keys = {"obs_to_action_p99_ms", "overhead_p50_ms", "ticks_executed_frac", "bytes_per_obs"}
        assert keys <= set(out) and "NOT measured" in out["notes"]
