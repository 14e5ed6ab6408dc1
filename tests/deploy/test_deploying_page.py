"""The no-hardware `vlash train` + `vlash run` commands of docs/deploying.md, run as written."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from vlash import cli
from vlash.sim.lerobot_robot import VlashSimRobot

ROOT = Path(__file__).resolve().parents[2]


def page_sim_commands() -> list[str]:
    section = (ROOT / "docs" / "deploying.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    # the block that trains with vlash (the LeRobot-CLI chain is tests/deploy/test_lerobot_plugin.py)
    (block,) = [b for b in blocks if "--robot.type=vlash_sim" in b and "vlash train" in b]
    return [line for line in block.splitlines() if line.startswith("vlash ")]


def test_deploying_page_no_hardware_commands_run_as_written(tmp_path, monkeypatch, capsys):
    commands = page_sim_commands()
    assert [c.split()[1] for c in commands] == ["train", "run"]
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    monkeypatch.chdir(tmp_path)
    for command in commands:
        assert cli.main(shlex.split(command)[1:]) == 0, command
    out = capsys.readouterr().out
    assert "vlash run: completed (duration)" in out
    robot = VlashSimRobot.last
    assert not robot.is_connected and robot.sent[-1] == robot.last_joints
