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
