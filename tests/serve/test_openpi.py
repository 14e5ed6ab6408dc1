"""Interop with openpi's own software, run from its own environment (.venv-openpi, made by
scripts/openpi_env.sh from PyPI's openpi-client and openpi-server): a stock openpi client
against `vlash serve`, and `vlash run --server=ws://...` against a stock openpi server."""

from __future__ import annotations

import json
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tests.serve.test_server import META, HashPolicy
from vlash import cli
from vlash.runtime.server import PolicyServer

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent / "openpi"
TOKEN = "a-token-of-32-bytes-for-the-test"


@pytest.fixture(scope="module")
def openpi_python() -> str:
    subprocess.run(["bash", str(ROOT / "scripts" / "openpi_env.sh")], check=True, timeout=600)
    return str(ROOT / ".venv-openpi" / "bin" / "python")


def _client(python: str, port: int, *args: str) -> list[dict]:
    out = subprocess.run(
        [python, str(HERE / "client.py"), str(port), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return [json.loads(line) for line in out.stdout.splitlines()]


@pytest.mark.parametrize("token", [None, TOKEN])
def test_a_stock_openpi_client_is_served_by_vlash_serve(openpi_python, token):
    srv = PolicyServer(HashPolicy(), META, token=token).start()
    try:
        first, second = _client(openpi_python, srv.port, *([token] if token else []))
    finally:
        srv.stop()
    expected = HashPolicy().infer(
        {
            "observation.state": np.array([[0.1, -0.2]], np.float32),
            "observation.images.front": np.full((1, 8, 8, 3), 3, np.uint8),
            "task": ["pick the cube"],
        }
    )[0]
    np.testing.assert_allclose(np.array(first["actions"]), expected, rtol=1e-6)
    assert first["dtype"] == "float32" and first["server_timing"] == ["infer_ms"]
    assert first["vlash_protocol"] == 2 and "policy" in first["meta_keys"]
    # openpi's error behaviour: the message as a text frame (the client raises), then closed
    assert "NaN" in second["error"] and "Error in inference server" in second["error"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def openpi_server(openpi_python, tmp_path):
    port, log = _free_port(), tmp_path / "received.jsonl"
    proc = subprocess.Popen([openpi_python, str(HERE / "server.py"), str(port), str(log)])
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.1)
    yield port, log
    proc.terminate()
    proc.wait(10)


def test_vlash_run_drives_a_stock_openpi_server(openpi_server, tmp_path, capsys):
    port, log = openpi_server
    report = tmp_path / "run.json"
    argv = [
        "run",
        "--robot.type=vlash_sim",
        f"--server=ws://127.0.0.1:{port}",
        "--server_horizon=10",
        "--task=reach the red target",
        "--mode=vlash",
        "--execution_horizon=4",
        "--duration=2",
        f"--json={report}",
    ]
    assert cli.main(argv) == 0, capsys.readouterr()
    rep = json.loads(report.read_text())
    assert rep["status"] == "completed" and rep["counters"]["sent_to_robot"] > 20
    assert rep["counters"]["stale_replies_discarded"] == 0
    received = [json.loads(line) for line in log.read_text().splitlines()]
    # unbatched, under openpi's names: the rolled-forward state travels as the state
    assert received and all(r["observation/state"] == [2] for r in received)
    assert all(
        r["observation/top"][-1] == 3 and r["prompt"] == "reach the red target" for r in received
    )


def test_rtc_against_a_stock_openpi_server_is_refused_clearly(openpi_server, capsys):
    port, _ = openpi_server
    argv = [
        "run",
        "--robot.type=vlash_sim",
        f"--server=127.0.0.1:{port}",
        "--server_horizon=10",
        "--mode=rtc",
        "--duration=1",
    ]
    assert cli.main(argv) != 0
    assert "stock openpi server takes no RTC guidance" in capsys.readouterr().err


def test_an_openpi_server_without_a_horizon_is_a_clear_error(openpi_server, capsys):
    port, _ = openpi_server
    assert (
        cli.main(["run", "--robot.type=vlash_sim", f"--server=127.0.0.1:{port}", "--duration=1"])
        != 0
    )
    assert "--server_horizon" in capsys.readouterr().err
