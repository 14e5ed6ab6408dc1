"""`vlash run --robot.type=vlash_sim --server=127.0.0.1:PORT` against a served tiny
small_vla: end to end, the handshake's feature check, a server lost mid-run."""

from __future__ import annotations

import threading
import time

import pytest

from tests.deploy.helpers import assert_held_and_disconnected, run_cli, tiny_small_vla
from vlash import cli
from vlash.runtime.server import PolicyServer
from vlash.serve import command


def serve(ckpt, port: int = 0) -> PolicyServer:
    policy, meta = command.load(command.ServePolicyConfig(path=str(ckpt), num_threads=1))
    return PolicyServer(policy, meta, port=port).start()


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return tiny_small_vla(tmp_path_factory.mktemp("serve") / "ckpt")


@pytest.mark.parametrize("extra", [(), ("--mode=rtc",), ("--quantize=2",), ("--mode=sync",)])
def test_vlash_run_against_vlash_serve(ckpt, tmp_path, extra):
    srv = serve(ckpt)
    try:
        rc, report, robot = run_cli(ckpt, tmp_path, f"--server=127.0.0.1:{srv.port}", *extra)
    finally:
        srv.stop()
    assert rc == 0 and report["status"] == "completed"
    assert report["counters"]["reconnects"] == 0
    assert report["counters"]["failed_inferences"] == 0
    assert report["metrics"]["inferences"] >= 2
    assert srv.stats.replies >= report["metrics"]["inferences"]
    assert_held_and_disconnected(robot)


def test_the_handshake_lists_every_mismatch_before_the_first_action(tmp_path, capsys):
    other = tiny_small_vla(tmp_path / "other", state_dim=3, num_cameras=2)
    srv = serve(other)
    try:
        rc = cli.main(
            [
                "run",
                "--robot.type=vlash_sim",
                f"--robot.calibration_dir={tmp_path / 'cal'}",
                f"--server=127.0.0.1:{srv.port}",
                "--duration=0.5",
            ]
        )
    finally:
        srv.stop()
    err = capsys.readouterr().err
    assert rc == 2 and "4 mismatches" in err and "action: the policy writes 3 dims" in err
    assert "state: the policy reads 3 dims" in err and "cameras: the policy reads 2" in err
    assert "task:" in err


def test_no_server_is_a_clear_error(tmp_path, capsys):
    srv = PolicyServer(object(), {}).start()  # type: ignore[arg-type]
    port = srv.port
    srv.stop()
    rc = cli.main(["run", "--robot.type=vlash_sim", f"--server=127.0.0.1:{port}"])
    assert rc == 2 and "Connection refused" in capsys.readouterr().err


def test_server_lost_mid_run_the_robot_holds_then_the_run_reconnects(ckpt, tmp_path):
    srv = serve(ckpt)
    port = srv.port
    state: dict = {}

    def outage() -> None:
        # the outage comes once the run is served (a loaded machine starts the CLI late)
        deadline = time.monotonic() + 60
        while srv.stats.replies < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.2)
        state["old"] = srv.stats
        srv.stop()
        time.sleep(0.5)
        state["new"] = serve(ckpt, port)

    t = threading.Thread(target=outage, daemon=True)
    t.start()
    try:
        rc, report, robot = run_cli(
            ckpt, tmp_path, f"--server=127.0.0.1:{port}", "--server_reconnect_s=10", duration=2.5
        )
    finally:
        t.join(5)
        if "new" in state:
            state["new"].stop()
    assert rc == 0 and report["status"] == "completed", report.get("error")
    c, m = report["counters"], report["metrics"]
    assert c["reconnects"] == 1
    assert c["failed_inferences"] == 1  # the request in flight at the outage, not re-sent
    assert m["stall_ticks"] >= 10  # held during the outage (~0.5 s at 50 Hz)
    assert state["new"].stats.replies >= 2  # the run went on with the new server
    statuses = [i["status"] for i in report["inferences"]]
    assert statuses.count("failed") == 1 and statuses[-3:].count("ok") >= 2
    assert_held_and_disconnected(robot)
