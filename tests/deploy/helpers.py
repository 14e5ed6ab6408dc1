"""A tiny small_vla checkpoint (images + state + task) and `vlash run` on the simulated arm."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vlash import cli
from vlash.core.action_space import ActionSpace
from vlash.policies import pretrained
from vlash.policies import small_vla as sv
from vlash.sim.lerobot_robot import VlashSimRobot

TASK = "reach the red target"


def tiny_small_vla(
    directory: Path, *, state_dim: int = 2, num_cameras: int = 1, offsets=(0, 1, 2, 3)
) -> Path:
    """An untrained SmallVLA small enough for CPU tests, saved as a vlash checkpoint."""
    torch.manual_seed(0)
    cfg = sv.SmallVLAConfig(
        state_dim=state_dim,
        action_dim=state_dim,
        horizon=8,
        num_cameras=num_cameras,
        image_size=16,
        patch_size=8,
        max_text_len=8,
        width=16,
        depth=1,
        heads=2,
        num_steps=2,
    )
    stats = {
        "observation.state": {"mean": np.zeros(state_dim), "std": np.ones(state_dim)},
        "action": {"mean": np.zeros(state_dim), "std": np.full(state_dim, 0.05)},
    }
    policy = sv.SmallVLAPolicy(
        sv.SmallVLA(cfg), sv.Normalizer.from_stats(stats), ActionSpace.absolute(state_dim)
    )
    meta = pretrained.PolicyMeta(
        "small_vla", 8, ActionSpace.absolute(state_dim), trained_offsets=tuple(offsets)
    )
    return pretrained.save(policy, directory, meta)


def run_cli(ckpt: Path, tmp: Path, *args: str, duration: float = 0.6) -> tuple[int, dict, Any]:
    """`vlash run` on vlash_sim through the CLI entry: (exit status, report, the robot)."""
    report = tmp / "run.json"
    report.unlink(missing_ok=True)
    argv = [
        "run",
        "--robot.type=vlash_sim",
        "--robot.image_size=32",
        f"--robot.calibration_dir={tmp / 'calibration'}",
        f"--policy.path={ckpt}",
        f"--task={TASK}",
        "--fps=50",
        "--execution_horizon=4",
        f"--duration={duration}",
        f"--json={report}",
        *args,
    ]
    rc = cli.main(argv)
    data = json.loads(report.read_text()) if report.exists() else {}
    return rc, data, VlashSimRobot.last


def assert_held_and_disconnected(robot: VlashSimRobot) -> None:
    """The last action the robot received keeps it where it was last read; it is disconnected."""
    assert not robot.is_connected and robot.disconnects == 1
    assert robot.sent, "the robot received no action"
    assert robot.sent[-1] == robot.last_joints
