"""vlash's LeRobot devices by LeRobot's own plugin rules, through LeRobot's own CLIs.

LeRobot 0.6.1 imports installed distributions named ``lerobot_robot_*`` (and the other
prefixes) before it parses a command line; ``packages/lerobot_robot_vlash`` is that
distribution (the set-up installs it). The chain a LeRobot user runs: ``lerobot-record`` two
episodes with the scripted teleoperator -> ``lerobot-replay`` one of them (the robot's
action log must hold the recorded actions exactly) -> ``lerobot-train`` an ACT policy on them
-> ``vlash run`` it on the simulated robot. (That LeRobot's discovery finds the devices in
a process that has not imported vlash: tests/policies/test_lerobot_e2e.py, in the fresh
process it starts for the vlash_pi05 plugin.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vlash.sim.config_lerobot_robot import VlashSimRobotConfig
from vlash.sim.config_lerobot_teleop import VlashScriptedTeleopConfig
from vlash.sim.lerobot_robot import VlashSimRobot
from vlash.sim.lerobot_teleop import VlashScriptedTeleop, minimum_jerk

BIN = Path(sys.executable).parent
FPS = 20
TASK = "reach the red target"


def start_cli(name: str, *args: str, cwd: Path) -> subprocess.Popen:
    """Start one of LeRobot's console scripts (a process that never imports vlash itself);
    two run side by side where they are independent (LeRobot's start-up is most of each)."""
    env = {**os.environ, "HF_HOME": str(cwd / "hf"), "HF_HUB_OFFLINE": "1"}
    return subprocess.Popen(
        [str(BIN / name), *args], cwd=cwd, env=env, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip


def finish(proc: subprocess.Popen, timeout: float = 150) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    assert proc.returncode == 0, f"{proc.args[0]} failed ({proc.returncode}):\n{out[-3000:]}"
    return out


def test_the_scripted_teleoperator_is_smooth_seeded_and_inside_the_joint_limits():
    cfg = VlashScriptedTeleopConfig(task="reach_jump", fps=FPS, segment_s=0.5, seed=3)
    teleop = VlashScriptedTeleop(cfg)
    teleop.connect()
    actions = np.array([list(teleop.get_action().values()) for _ in range(200)])
    again = VlashScriptedTeleop(cfg)
    again.connect()
    assert np.array_equal(actions, [list(again.get_action().values()) for _ in range(200)])
    other = VlashScriptedTeleop(VlashScriptedTeleopConfig(task="reach_jump", fps=FPS, seed=4))
    other.connect()
    assert not np.allclose(actions[:40], [list(other.get_action().values()) for _ in range(40)])
    arm = teleop._arm
    assert (actions >= arm.joint_low).all() and (actions <= arm.joint_high).all()
    assert np.abs(actions - teleop._home).max() <= cfg.amplitude + 1e-9
    # the arm can follow it: per-tick steps under the joint speed limit, and it moves
    steps = np.abs(np.diff(actions, axis=0)).max()
    assert 0 < steps <= arm.max_joint_velocity / FPS
    assert np.ptp(actions, axis=0).min() > 0.1
    assert minimum_jerk(0.0) == 0.0 and minimum_jerk(1.0) == 1.0 and minimum_jerk(0.5) == 0.5
    with pytest.raises(ValueError, match="fps and segment_s"):
        VlashScriptedTeleopConfig(segment_s=0)


def test_the_sim_robot_has_a_lerobot_camera_and_logs_what_it_executes(tmp_path):
    log = tmp_path / "actions.jsonl"
    robot = VlashSimRobot(
        VlashSimRobotConfig(calibration_dir=tmp_path, image_size=32, disturbance=0, action_log=log)
    )
    assert list(robot.cameras) == ["top"] and not robot.cameras["top"].is_connected
    robot.connect()
    cam = robot.cameras["top"]
    assert cam.is_connected and (cam.width, cam.height, cam.fps) == (32, 32, 20)
    obs = robot.get_observation()
    assert np.array_equal(cam.async_read(), obs["top"])
    sent = [robot.send_action({"shoulder.pos": 0.1 * i, "elbow.pos": -0.1 * i}) for i in range(3)]
    robot.disconnect()
    assert [json.loads(line) for line in log.read_text().splitlines()] == sent


@pytest.fixture(scope="module")
def lerobot_runs(tmp_path_factory) -> dict:
    """LeRobot's CLIs on vlash's devices, independent ones side by side: lerobot-record (two
    1 s episodes, the scripted teleoperator) with lerobot-teleoperate (1 s), then
    lerobot-replay (episode 1, the robot logging what it executes) with lerobot-train (ACT,
    2 steps) on the recording."""
    work = tmp_path_factory.mktemp("lerobot_cli")
    robot = ["--robot.type=vlash_sim", "--robot.image_size=32", f"--robot.fps={FPS}",
             f"--robot.calibration_dir={work / 'calibration'}"]  # fmt: skip
    dataset = ["--dataset.repo_id=local/vlash_sim_demo", f"--dataset.root={work / 'ds'}"]
    record = start_cli(
        "lerobot-record", *robot, "--teleop.type=vlash_scripted", f"--teleop.fps={FPS}",
        *dataset, f"--dataset.single_task={TASK}", f"--dataset.fps={FPS}",
        "--dataset.num_episodes=2", "--dataset.episode_time_s=1", "--dataset.reset_time_s=0",
        "--dataset.push_to_hub=false", "--dataset.video=false", "--display_data=false",
        "--play_sounds=false", cwd=work,
    )  # fmt: skip
    teleop_dir = work / "teleop"
    teleop_dir.mkdir()
    teleoperate = start_cli(
        "lerobot-teleoperate", "--robot.type=vlash_sim", "--robot.image_size=32",
        f"--robot.calibration_dir={teleop_dir / 'calibration'}",
        f"--robot.action_log={teleop_dir / 'actions.jsonl'}", "--teleop.type=vlash_scripted",
        f"--teleop.fps={FPS}", f"--fps={FPS}", "--teleop_time_s=1", cwd=teleop_dir,
    )  # fmt: skip
    runs = {"record": finish(record), "teleoperate": finish(teleoperate), "work": work}
    replay = start_cli(
        "lerobot-replay", *robot, f"--robot.action_log={work / 'replay.jsonl'}", *dataset,
        "--dataset.episode=1", "--play_sounds=false", cwd=work,
    )  # fmt: skip
    train = start_cli(
        "lerobot-train", "--policy.type=act", "--policy.device=cpu",
        "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
        "--policy.dim_model=16", "--policy.n_heads=2", "--policy.dim_feedforward=32",
        "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
        "--policy.n_vae_encoder_layers=1", "--policy.chunk_size=8", "--policy.n_action_steps=8",
        *dataset, "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2",
        "--wandb.enable=false", f"--output_dir={work / 'train'}", cwd=work,
    )  # fmt: skip
    runs["replay"], runs["train"] = finish(replay), finish(train)
    return runs


def _episode_actions(root: Path, episode: int) -> np.ndarray:
    import pyarrow.parquet as pq

    table = pq.read_table(sorted((root / "data").rglob("*.parquet"))[0]).to_pandas()
    rows = table[table["episode_index"] == episode].sort_values("frame_index")
    return np.stack(rows["action"].to_numpy()).astype(np.float32)


def test_lerobot_record_then_replay_sends_the_recorded_actions_exactly(lerobot_runs):
    work = lerobot_runs["work"]
    assert "Recording episode 1" in lerobot_runs["record"]
    recorded_actions = _episode_actions(work / "ds", 1)
    # 1 s at 20 fps, both joints; LeRobot's recorder drops a frame whose tick runs late (seen
    # once in CI, 19 frames, while lerobot-teleoperate shared the two cores)
    assert FPS - 2 <= len(recorded_actions) <= FPS and recorded_actions.shape[1] == 2
    replayed = np.array(
        [
            [a["shoulder.pos"], a["elbow.pos"]]
            for a in map(json.loads, (work / "replay.jsonl").open())
        ],
        dtype=np.float32,
    )
    np.testing.assert_array_equal(replayed, recorded_actions)
    # episode 1 continues the script (it is not a copy of episode 0)
    first = _episode_actions(work / "ds", 0)
    n = min(len(first), len(recorded_actions))  # either episode may have lost a late frame
    assert not np.allclose(first[:n], recorded_actions[:n])


def test_lerobot_train_on_the_recording_then_vlash_run_drives_the_sim_with_it(lerobot_runs):
    from vlash import cli

    work = lerobot_runs["work"]
    ckpt = work / "train" / "checkpoints" / "last" / "pretrained_model"
    assert (ckpt / "model.safetensors").is_file()
    report = work / "run.json"
    status = cli.main(
        [
            "run",
            "--robot.type=vlash_sim",
            "--robot.image_size=32",
            f"--robot.calibration_dir={work / 'calibration'}",
            f"--policy.path={ckpt}",
            "--policy.device=cpu",
            "--mode=vlash",
            "--duration=1",
            f"--json={report}",
        ]
    )
    result = json.loads(report.read_text())
    assert status == 0 and result["status"] == "completed", result.get("error")
    assert result["robot"] == "vlash_sim" and result["first_action_s"] is not None
    assert VlashSimRobot.last is not None and len(VlashSimRobot.last.sent) > 0


def test_lerobot_teleoperate_drives_the_sim_headless(lerobot_runs):
    log = lerobot_runs["work"] / "teleop" / "actions.jsonl"
    executed = np.array([[a["shoulder.pos"], a["elbow.pos"]] for a in map(json.loads, log.open())])
    script = VlashScriptedTeleop(VlashScriptedTeleopConfig(fps=FPS))
    assert len(executed) >= 5  # about 20 at 20 fps, fewer on a loaded machine
    np.testing.assert_allclose(executed, [script.target(i) for i in range(len(executed))])


def test_lerobots_async_robot_client_finds_the_sim_and_drives_it_with_its_policy_server(
    lerobot_runs,
):
    """LeRobot's own async inference (`python -m lerobot.async_inference.policy_server` and
    `...robot_client`, gRPC on loopback) with `--robot.type=vlash_sim` and no flag: the
    client's plugin discovery finds the sim, the server runs the ACT trained on the
    recording, and the sim executes its actions (logged by the robot)."""
    import socket
    import time

    work = lerobot_runs["work"]
    ckpt = work / "train" / "checkpoints" / "last" / "pretrained_model"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = work / "async_actions.jsonl"
    env = {**os.environ, "HF_HOME": str(work / "hf"), "HF_HUB_OFFLINE": "1"}
    py = str(BIN / "python")
    procs: list[subprocess.Popen] = []

    def start(name: str, *args: str) -> None:
        with open(work / f"async_{name}.log", "w") as out:  # the child keeps its own handle
            procs.append(subprocess.Popen(
                [py, "-m", f"lerobot.async_inference.{name}", *args],
                cwd=work, env=env, stdout=out, stderr=subprocess.STDOUT,
            ))  # fmt: skip

    def wait_for(what, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not what():
            if any(p.poll() is not None for p in procs):
                return what()
            time.sleep(0.5)
        return what()

    def actions() -> list[str]:
        return log.read_text().splitlines() if log.exists() else []

    try:
        start("policy_server", "--host=127.0.0.1", f"--port={port}", f"--fps={FPS}")
        server_log = work / "async_policy_server.log"
        assert wait_for(lambda: "PolicyServer started" in server_log.read_text(), 90), (
            server_log.read_text()[-2000:]
        )
        start(
            "robot_client", "--robot.type=vlash_sim", "--robot.image_size=32",
            f"--robot.fps={FPS}", f"--robot.calibration_dir={work / 'calibration'}",
            f"--robot.action_log={log}", f"--server_address=127.0.0.1:{port}",
            "--policy_type=act", f"--pretrained_name_or_path={ckpt}", "--policy_device=cpu",
            "--actions_per_chunk=8", f"--fps={FPS}", f"--task={TASK}",
        )  # fmt: skip
        # a LeRobot start-up, the policy's load on the server, two cores
        wait_for(lambda: len(actions()) >= 10, 150)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    client_log = (work / "async_robot_client.log").read_text()
    assert "invalid choice" not in client_log, client_log[-2000:]
    executed = [json.loads(line) for line in actions()]
    assert len(executed) >= 10, (
        f"sim executed {len(executed)} actions\nclient:\n{client_log[-2000:]}\nserver:\n"
        + (work / "async_policy_server.log").read_text()[-2000:]
    )
    arr = np.array([[a["shoulder.pos"], a["elbow.pos"]] for a in executed])
    assert np.isfinite(arr).all() and np.ptp(arr, axis=0).max() > 0  # the policy's, moving


def test_vlash_run_registers_device_plugins_only_and_a_policy_plugin_on_first_need():
    """`vlash run` imports LeRobot's device plugins before parsing; a policy plugin (pi0.5's
    costs ~10 s: transformers) only when a checkpoint's type needs it. The README sim
    example's first action came 20 s after start when every plugin was imported."""
    code = """
import sys
from vlash.deploy.config import register_lerobot_devices
from lerobot.robots.config import RobotConfig
register_lerobot_devices()
print("sim:", "vlash_sim" in RobotConfig.get_known_choices())
print("policy-plugin:", "lerobot_policy_vlash" in sys.modules)
from vlash.policies.lerobot_adapters import policy_class
print(policy_class("vlash_pi05").__name__)
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=110, check=True
    ).stdout.split()
    assert out[-5:] == ["sim:", "True", "policy-plugin:", "False", "VlashPi05Policy"]
