"""The README's "A tour in ten lines", run as written in a fresh directory: train, the quick
delay sweep, `vlash run` on the simulated robot, and `vlash serve` with `vlash run --server`
(the one change: the served port, 8765 in the README, is a free one here, since the machine
is shared)."""

from __future__ import annotations

import json
import re
import shlex
import socket
import subprocess
import sys
from pathlib import Path

from vlash import cli
from vlash.sim.lerobot_robot import VlashSimRobot

ROOT = Path(__file__).resolve().parents[1]


def tour_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## A tour in ten lines", 1)[1].split("\n### ", 1)[0]
    (block,) = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    return [line for line in block.splitlines() if line.startswith("vlash ")]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_readme_tour_runs_as_written(tmp_path, monkeypatch, capsys, caplog):
    commands = tour_commands()
    assert [c.split()[1] for c in commands] == ["train", "bench", "run", "serve", "run"]
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    monkeypatch.chdir(tmp_path)
    train, bench, run, serve, remote = commands
    for command in (train, bench, run):
        assert cli.main(shlex.split(command)[1:]) == 0, command
    # the sim example's roll-forward is right (the arm's rate limit is in it): no warning
    assert not [r for r in caplog.records if "roll-forward off" in r.getMessage()]
    sweep = json.loads((tmp_path / "outputs/tour/delays/delays.json").read_text())
    assert {r["method"] for r in sweep["results"]} == {"sync", "naive", "vlash", "rtc"}
    assert VlashSimRobot.last.sent, "vlash run sent no action"

    port = str(_free_port())
    assert serve.endswith(" &") and "8765" in serve and "8765" in remote
    serve_argv = shlex.split(serve.removesuffix(" &").replace("8765", port))[1:]
    proc = subprocess.Popen(
        [sys.executable, "-m", "vlash.cli", *serve_argv],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert f"on 127.0.0.1:{port}" in first, first
        capsys.readouterr()
        assert cli.main(shlex.split(remote.replace("8765", port))[1:]) == 0, remote
        assert "vlash run: completed (duration)" in capsys.readouterr().out
        robot = VlashSimRobot.last
        assert robot.sent and not robot.is_connected
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "requests" in out and "error replies 0" in out, out
