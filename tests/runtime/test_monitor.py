"""The roll-forward monitor: silent when the roll-forward is right, loud when it is wrong."""

import logging

import numpy as np
import pytest

from tests.fixtures.scaled_reach import SPACE, ScaledReachEnv, ScriptedExpert
from tests.runtime.helpers import CounterRobot
from vlash.core.action_space import ActionSpace
from vlash.runtime.adapters import GymRobot
from vlash.runtime.clock import SimClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.monitor import MonitorConfig, RollForwardError
from vlash.runtime.workers import SimulatedDelayWorker


class _Expert(ScriptedExpert):
    def __init__(self, space):
        super().__init__()
        self.action_space = space


def _run(space, monitor=None, delay=2):
    robot = GymRobot(ScaledReachEnv(), SPACE)
    engine = Engine(
        robot,
        SimulatedDelayWorker(_Expert(space), delay),
        EngineConfig(mode="vlash", execution_horizon=4, monitor=monitor or MonitorConfig()),
        SimClock(),
    )
    return engine.run(60, seed=0), robot


def test_right_rollforward_is_silent(caplog):
    with caplog.at_level(logging.WARNING, logger="vlash.runtime.monitor"):
        tl, _ = _run(SPACE)
    m = tl.metrics()
    assert m["rollforward_checks"] >= 5
    assert m["rollforward_rel_error_max"] < 1e-9  # the env is exactly what the space says
    assert tl.rollforward_dims == (0, 1, 2)  # the finger width is driven by an effort
    assert m["rollforward_warning"] is None and not caplog.records


def test_unitless_sum_warns_with_numbers(caplog):
    # the failure: ActionSpace.delta(4) sums raw actions, 100x too far, and rolls
    # the finger width with gripper efforts
    with caplog.at_level(logging.WARNING, logger="vlash.runtime.monitor"):
        tl, _ = _run(ActionSpace.delta(4))
    m = tl.metrics()
    assert m["rollforward_rel_error_max"] > 10
    assert "roll-forward off" in m["rollforward_warning"]
    assert any("roll-forward off" in r.getMessage() for r in caplog.records)
    check = tl.rollforward_checks[0]
    assert check.tick == check.start_tick + tl.inferences[check.request_id].pending


def test_strict_stops_the_run():
    with pytest.raises(RollForwardError, match="scale"):
        _run(ActionSpace.delta(4), MonitorConfig(strict=True))


def test_naive_and_sync_are_not_checked():
    for mode in ("naive", "sync"):
        robot = CounterRobot()
        engine = Engine(
            robot,
            SimulatedDelayWorker(_CounterPolicy(), 1),
            EngineConfig(mode=mode, execution_horizon=2),
            SimClock(),
        )
        assert engine.run(12).rollforward_checks == []


def test_exact_counter_rollforward_checked_every_chunk():
    robot = CounterRobot(num_envs=2)
    tl = Engine(
        robot,
        SimulatedDelayWorker(_CounterPolicy(), 2),
        EngineConfig(mode="vlash", execution_horizon=4),
        SimClock(),
    ).run(20)
    assert len(tl.rollforward_checks) >= 3
    for c in tl.rollforward_checks:
        np.testing.assert_allclose(c.error, 0.0)
        assert c.active.all()


class _CounterPolicy:
    horizon = 8
    action_space = ActionSpace.delta(1)
    supports_rtc = False

    def infer(self, observation, rtc=None):
        b = observation["observation.state"].shape[0]
        return np.full((b, 8, 1), 0.5)


def _checks(ratios, motions=None):
    """One-env, one-dim checks whose error is `ratio` times their motion (default 0.1)."""
    from vlash.runtime.timeline import RollForwardCheck

    motions = motions or [0.1] * len(ratios)
    return [
        RollForwardCheck(
            request_id=i,
            start_tick=4 * i,
            tick=4 * i + 1,
            error=np.array([[r * m]]),
            motion=np.array([[m]]),
            active=np.ones(1, dtype=bool),
        )
        for i, (r, m) in enumerate(zip(ratios, motions, strict=True))
    ]


def _verdict(ratios, config=None, motions=None):
    from vlash.runtime.monitor import RollForwardMonitor
    from vlash.runtime.timeline import Timeline

    tl = Timeline(mode="vlash", period_s=0.05, real_time=False, execution_horizon=4, horizon=8)
    mon = RollForwardMonitor(config or MonitorConfig(), ActionSpace.absolute(1), tl, quiet=True)
    return mon.replay(_checks(ratios, motions))


def test_a_transient_from_rest_is_not_reported_a_lasting_error_is():
    start = [3.0, 2.5, 2.0, 1.5]  # the servo lags its first commands while it accelerates
    assert _verdict(start + [0.2] * 30) is None
    assert "dim 0" in _verdict(
        start + [0.2] * 30, MonitorConfig(persist=1, loud=1.0, motion_floor=0.0)
    )  # old rule
    lasting = _verdict([2.0] * 12)  # a wrong sign: ~2 on every check
    assert lasting and "dim 0: 2.00" in lasting
    assert _verdict([2.0] * 9) is None  # fewer than 10 checks: no median yet
    assert _verdict([0.2, 2.0] * 10)  # wrong on half the checks: the median says so
    assert _verdict([50.0] * 3)  # units off by orders of magnitude: from the third check
    with pytest.raises(ValueError, match="loud"):
        MonitorConfig(threshold=2.0, loud=1.0)


def test_a_still_arm_is_judged_against_the_runs_motion_not_its_noise():
    # 20 checks of real motion, then the arm holds a pose: a tiny error, twice its tiny motion
    ratios, motions = [0.2] * 20 + [2.0] * 30, [0.1] * 20 + [0.001] * 30
    assert _verdict(ratios, motions=motions) is None
    assert _verdict(ratios, MonitorConfig(motion_floor=0.0), motions=motions)


def test_monitor_benchmark_quick_false_alarms_and_detections(tmp_path):
    """`python -m vlash.bench.monitor` at its smallest: the calibrated / exact spaces are
    not reported, units 10x off are, and the JSON holds both rules per space."""
    import json

    from vlash.bench import monitor as bench

    out = tmp_path / "monitor.json"
    argv = ["--tasks", "goalie", "--sessions", "1", "--episodes", "3", "--delays", "2"]
    assert bench.main([*argv, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    by = {(s["suite"], s["action_kind"], s["space"], s["rule"]): s for s in data["summary"]}
    for suite in ("kinematic", "dynamics"):
        for kind in ("delta", "absolute"):
            assert by[(suite, kind, "correct", "default")]["alarm_rate"] == 0.0
            assert by[(suite, kind, "x10", "default")]["alarm_rate"] == 1.0
    assert {r["space"] for r in data["runs"]} == {"correct", "x10", "x0.1", "sign", "degrees"}
