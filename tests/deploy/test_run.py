"""`vlash run` end to end on the simulated LeRobot robot (vlash_sim), through the CLI entry:
every mode, quantization, dry run, the pre-flight check, faults (missing frames, policy
errors, Ctrl-C) and, on every path, the hold action and the disconnect."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from tests.deploy.helpers import TASK, assert_held_and_disconnected, run_cli, tiny_small_vla
from vlash.core.action_space import ActionSpace
from vlash.deploy import run as deploy_run
from vlash.deploy.features import FeatureMismatchError
from vlash.deploy.loading import PolicyFactory
from vlash.sim.lerobot_robot import VlashSimRobot


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return tiny_small_vla(tmp_path_factory.mktemp("ckpt") / "pretrained_model")


@pytest.mark.parametrize("mode", ["sync", "naive", "vlash", "rtc"])
def test_every_mode_runs_for_its_duration_then_holds_and_disconnects(ckpt, tmp_path, mode):
    rc, report, robot = run_cli(ckpt, tmp_path, f"--mode={mode}", "--policy.num_threads=1")
    assert rc == 0 and report["status"] == "completed" and report["stop_reason"] == "duration"
    assert report["mode"] == mode and report["metrics"]["inferences"] >= 2
    executed = report["counters"]["sent_to_robot"]
    assert executed == report["metrics"]["ticks"] >= 10
    assert len(robot.sent) == executed + 1  # every tick, then the hold
    assert report["first_action_s"] is not None
    assert_held_and_disconnected(robot)
    offsets = {i["offset"] for i in report["inferences"]}
    assert offsets <= {0, 1, 2, 3} if mode == "vlash" else offsets == {None}


def test_quantized_vlash_runs_macro_actions(ckpt, tmp_path):
    cfg = deploy_run.parse(
        [
            "--robot.type=vlash_sim",
            "--robot.image_size=32",
            f"--robot.calibration_dir={tmp_path}",
            f"--policy.path={ckpt}",
            f"--task={TASK}",
            "--fps=50",
            "--duration=0.5",
            "--quantize=2",
            "--execution_horizon=2",
        ]
    )
    result = deploy_run.run(cfg)
    assert result.exit_code == 0 and result.timeline is not None
    assert result.timeline.horizon == 4  # ceil(8 / 2) macro-actions per chunk
    assert_held_and_disconnected(VlashSimRobot.last)


def test_dry_run_infers_and_sends_nothing(ckpt, tmp_path):
    rc, report, robot = run_cli(ckpt, tmp_path, "--dry_run=true")
    assert rc == 0 and report["metrics"]["inferences"] >= 2
    assert report["counters"]["actions"] > 0 and report["counters"]["sent_to_robot"] == 0
    assert robot.sent == [] and robot.disconnects == 1 and not robot.is_connected


def test_dry_run_does_not_judge_the_roll_forward(ckpt, tmp_path):
    """Nothing moves in a dry run, so a rolled-forward state cannot come true: the monitor
    is off (it warned before, with errors ~10^6 times the motion)."""
    rc, report, _ = run_cli(ckpt, tmp_path, "--dry_run=true", "--mode=vlash", duration=1.0)
    assert rc == 0 and report["metrics"]["inferences"] >= 3
    assert report["metrics"]["rollforward_checks"] == 0
    assert report["metrics"]["rollforward_warning"] is None


def test_preflight_lists_every_mismatch_before_connecting(tmp_path, capsys):
    bad = tiny_small_vla(tmp_path / "bad", state_dim=3, num_cameras=2)
    rc, _, robot = run_cli(
        bad,
        tmp_path,
        "--task=",
        '--rename_map={"observation.images.side": "observation.images.cam1"}',
    )
    err = capsys.readouterr().err
    assert rc == 2 and "5 mismatches" in err
    for what in (
        "--rename_map renames ['observation.images.side']",
        "state: the policy reads 3 dims",
        "action: the policy writes 3",
        "cameras: the policy reads 2, the robot provides 1",
        '--task="..."',
    ):
        assert what in err
    assert robot.connects == 0
    cfg = deploy_run.parse(
        ["--robot.type=vlash_sim", f"--robot.calibration_dir={tmp_path}", f"--policy.path={bad}"]
    )
    with pytest.raises(FeatureMismatchError) as e:
        deploy_run.run(cfg)
    assert len(e.value.mismatches) == 4


def test_rename_map_renames_the_camera_the_policy_sees(ckpt, tmp_path, monkeypatch):
    seen: list[set[str]] = []
    real = PolicyFactory.__call__

    class Spy:
        def __init__(self, policy):
            self.policy = policy
            self.horizon, self.action_space = policy.horizon, policy.action_space
            self.supports_rtc = policy.supports_rtc

        def infer(self, observation, rtc=None):
            seen.append({k for k in observation if k.startswith("observation.images.")})
            return self.policy.infer(observation, rtc)

    monkeypatch.setattr(PolicyFactory, "__call__", lambda self: Spy(real(self)))
    rc, report, robot = run_cli(
        ckpt, tmp_path, '--rename_map={"observation.images.top": "observation.images.cam0"}'
    )
    assert rc == 0 and seen and all(s == {"observation.images.cam0"} for s in seen)
    assert_held_and_disconnected(robot)


def test_missing_frames_are_reused_then_the_robot_holds(ckpt, tmp_path):
    rc, report, robot = run_cli(
        ckpt,
        tmp_path,
        "--robot.drop_frames_every=8",
        "--robot.drop_frames_for=5",
        "--faults.max_frame_reuse=2",
        duration=1.0,
    )
    c = report["counters"]
    assert rc == 0 and robot.dropped_frames >= 5
    drops = robot.dropped_frames // 5 + (robot.dropped_frames % 5 > 0)
    assert c["reused_frames"] >= 2 * (drops - 1) and c["reused_frames"] <= 2 * drops
    assert c["frames_out"] >= 3 * (drops - 1) and c["held_ticks"] == c["frames_out"] > 0
    assert_held_and_disconnected(robot)


class Flaky:
    """Wraps a policy: calls number `fail_from` .. `fail_from + fails - 1` raise."""

    def __init__(self, policy, fail_from: int, fails: int):
        self.policy, self.fail_from, self.fails, self.calls = policy, fail_from, fails, 0
        self.horizon, self.action_space = policy.horizon, policy.action_space
        self.supports_rtc = policy.supports_rtc

    def infer(self, observation, rtc=None):
        self.calls += 1
        if self.fail_from <= self.calls < self.fail_from + self.fails:
            raise RuntimeError("policy exploded")
        return self.policy.infer(observation, rtc)


def _flaky(monkeypatch, fail_from, fails):
    real = PolicyFactory.__call__
    monkeypatch.setattr(PolicyFactory, "__call__", lambda self: Flaky(real(self), fail_from, fails))


def test_policy_error_is_retried_and_the_run_goes_on(ckpt, tmp_path, monkeypatch):
    _flaky(monkeypatch, fail_from=4, fails=2)  # after the two warm-up calls
    rc, report, robot = run_cli(ckpt, tmp_path, "--faults.inference_retries=2")
    assert rc == 0 and report["counters"]["failed_inferences"] == 2
    assert [i["status"] for i in report["inferences"]].count("failed") == 2
    assert_held_and_disconnected(robot)


def test_policy_error_past_the_retries_holds_and_stops(ckpt, tmp_path, monkeypatch):
    _flaky(monkeypatch, fail_from=4, fails=10**6)
    rc, report, robot = run_cli(ckpt, tmp_path, "--faults.inference_retries=2", duration=30)
    assert rc == 1 and report["status"] == "fault"
    assert "InferenceError" in report["error"] and "policy exploded" in report["error"]
    assert report["counters"]["failed_inferences"] == 2
    assert_held_and_disconnected(robot)


def test_policy_failing_on_the_first_observation_is_one_clear_error(ckpt, tmp_path, monkeypatch):
    _flaky(monkeypatch, fail_from=1, fails=1)
    rc, report, robot = run_cli(ckpt, tmp_path)
    assert rc == 1 and "failed on the robot's first observation" in report["error"]
    assert report["metrics"] is None
    assert_held_and_disconnected(robot)


def _signal_after_actions(n: int, times: int, gap_s: float) -> threading.Thread:
    """SIGINT to this process once the robot has received n actions (then `times - 1` more)."""

    def go():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            robot = VlashSimRobot.last
            if robot is not None and len(robot.sent) >= n:
                break
            time.sleep(0.005)
        for _ in range(times):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(gap_s)

    t = threading.Thread(target=go, daemon=True)
    VlashSimRobot.last = None
    t.start()
    return t


def test_first_sigint_holds_then_stops_cleanly(ckpt, tmp_path):
    before = signal.getsignal(signal.SIGINT)
    t = _signal_after_actions(10, times=1, gap_s=0)
    rc, report, robot = run_cli(ckpt, tmp_path, duration=0)  # until stopped
    t.join()
    assert rc == 0 and report["status"] == "stopped" and report["stop_reason"] == "SIGINT"
    assert_held_and_disconnected(robot)
    assert signal.getsignal(signal.SIGINT) is before


def test_second_sigint_exits_at_once_and_still_disconnects(ckpt, tmp_path):
    t = _signal_after_actions(10, times=2, gap_s=0.3)
    with pytest.raises(SystemExit) as e:  # the second one lands in the slow return to start
        run_cli(
            ckpt,
            tmp_path,
            "--return_to_initial_position=true",
            "--return_duration_s=20",
            duration=0,
        )
    t.join()
    robot = VlashSimRobot.last
    assert e.value.code == 1 and not robot.is_connected and robot.disconnects == 1
    assert len(robot.sent) < 10 + 20 * 50  # it did not finish the return


def test_return_to_initial_position_ends_at_the_start_pose(ckpt, tmp_path):
    rc, _, robot = run_cli(
        ckpt, tmp_path, "--return_to_initial_position=true", "--return_duration_s=0.2"
    )
    assert rc == 0 and not robot.is_connected
    assert robot.sent[-1] == pytest.approx(robot.initial_joints)  # the pose read at start-up
    assert robot.sent[-1] != pytest.approx(robot.last_joints)  # it had moved away


def test_process_worker(ckpt, tmp_path):
    rc, report, robot = run_cli(ckpt, tmp_path, "--worker=process", duration=0.5)
    assert rc == 0 and report["metrics"]["inferences"] >= 2
    assert_held_and_disconnected(robot)


def test_display_data_without_rerun_is_a_clear_error(ckpt, tmp_path, capsys):
    try:  # rerun is an optional extra, not installed in the test environment
        import rerun  # noqa: F401

        pytest.skip("rerun is installed")
    except ImportError:
        pass
    rc, _, robot = run_cli(ckpt, tmp_path, "--display_data=true")
    assert rc == 2 and "pip install 'vlash[rerun]'" in capsys.readouterr().err
    assert robot.connects == 0


def test_startup_to_first_action_is_reported(ckpt, tmp_path):
    rc, report, _ = run_cli(ckpt, tmp_path, "--mode=vlash", "--policy.num_threads=1")
    assert rc == 0 and 0 < report["first_action_s"] < 60
    print(f"first action {report['first_action_s']:.2f} s after the command")
    assert np.isfinite(report["metrics"]["latency_ms_mean"])


def _head(directory, mode: str):
    import torch

    from vlash.core import features
    from vlash.policies import a2c2

    cfg = a2c2.A2C2Config(obs_keys=(features.STATE,), obs_dim=2, action_dim=2, hidden=8)
    head = a2c2.A2C2Head(cfg)
    with torch.no_grad():
        head.out.bias.fill_(0.1)
    return a2c2.save(head, a2c2.A2C2Meta(cfg, "ckpt", mode, 3), directory)


def test_an_a2c2_head_corrects_every_executed_tick(ckpt, tmp_path):
    head = _head(tmp_path / "head", "vlash")
    rc, report, robot = run_cli(
        ckpt, tmp_path, "--mode=vlash", "--policy.num_threads=1", f"--corrector.path={head}"
    )
    assert rc == 0 and report["status"] == "completed"
    m = report["metrics"]
    assert m["corrector_ms_p50"] is not None and m["corrector_ms_p99"] >= m["corrector_ms_p50"]
    assert m["corrections_rejected"] == 0
    assert_held_and_disconnected(robot)


def test_a_head_trained_for_another_mode_is_refused_before_the_robot_connects(
    ckpt, tmp_path, capsys
):
    head = _head(tmp_path / "head", "naive")
    VlashSimRobot.last = None
    rc, report, robot = run_cli(ckpt, tmp_path, "--mode=vlash", f"--corrector.path={head}")
    assert rc == 2 and report == {}
    assert "trained for --mode=naive, not --mode=vlash" in capsys.readouterr().err
    assert robot is None or (not robot.is_connected and not robot.sent)


class FarTargets:
    """Absolute joint targets 1 rad past the measured state: the arm (speed-limited) is
    still moving toward them when the run ends."""

    horizon = 8
    action_space = ActionSpace.absolute(2)
    supports_rtc = False

    def infer(self, obs, rtc=None):
        state = np.asarray(obs["observation.state"], np.float32)
        return np.repeat(state[:, None, :] + 1.0, self.horizon, axis=1)


def test_the_exit_hold_is_the_measured_state_not_the_last_command(ckpt, tmp_path, monkeypatch):
    from vlash.runtime.workers import ThreadWorker

    monkeypatch.setattr(deploy_run, "make_worker", lambda cfg, factory: ThreadWorker(FarTargets()))
    rc, report, robot = run_cli(ckpt, tmp_path, "--mode=naive")
    assert rc == 0 and report["status"] == "completed"
    # the last command was 1 rad away: repeating it would keep the arm moving
    assert robot.sent[-2] != robot.last_joints
    assert_held_and_disconnected(robot)  # the hold: where the arm was last measured


def test_the_sim_arms_rate_limit_makes_the_roll_forward_exact(ckpt, tmp_path):
    """An untrained policy commands targets the arm cannot reach in one tick: the roll-forward
    clamps each step by the robot's max_relative_target, so it lands where the arm does (the
    README's sim example warned 'roll-forward off, dim 1: 9.98' before)."""
    rc, report, robot = run_cli(ckpt, tmp_path, "--mode=vlash", duration=1.5)
    m = report["metrics"]
    assert rc == 0 and m["rollforward_checks"] >= 3
    assert m["rollforward_rel_error_max"] < 1e-6 and m["rollforward_warning"] is None
    # (without the limit in the roll-forward: 4.4 here)
