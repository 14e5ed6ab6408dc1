"""Bad input and faults: clear errors or documented safe behaviour, never a hang, never a
stale action, and the worker is always shut down."""

import time

import numpy as np
import pytest

from vlash.core import features
from vlash.runtime.clock import SimClock, WallClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.errors import (
    ChunkError,
    InferenceError,
    InferenceTimeoutError,
    ObservationError,
    WorkerDiedError,
)
from vlash.runtime.workers import ProcessWorker, SimulatedDelayWorker, ThreadWorker

from .helpers import BadPolicy, CounterRobot, EchoPolicy, FailingFactory, SleepyPolicy


def sim_engine(policy, robot=None, delay=2, **cfg):
    cfg.setdefault("execution_horizon", 4)
    return Engine(
        robot or CounterRobot(),
        SimulatedDelayWorker(policy, delay),
        EngineConfig(**cfg),
        SimClock(),
    )


@pytest.mark.parametrize("what,match", [("nan", "NaN"), ("shape", "shape")])
def test_bad_chunk_raises_before_execution(what, match):
    robot = CounterRobot()
    eng = sim_engine(BadPolicy(what, at=1), robot, mode="naive")
    with pytest.raises(ChunkError, match=match):
        eng.run(20)
    # nothing of the bad chunk 1 (values 100..107) was ever sent
    assert all(float(a[0, 0]) < 100 for a in robot.sent)


def test_bad_chunk_drop_keeps_old_chunk_and_counts():
    robot = CounterRobot()
    eng = sim_engine(BadPolicy("nan", at=1), robot, mode="vlash", on_bad_chunk="drop")
    tl = eng.run(14)
    assert tl.dropped_chunks == 1
    assert tl.inferences[1].status == "dropped"
    sent = [float(a[0, 0]) for a in robot.sent]
    assert not any(100 <= v < 200 for v in sent)
    # after the drop the old chunk ran to its planned hand-over, then the robot held still
    # (stall, zero delta) until chunk 2 took over
    assert "starved" in tl.stall_reasons
    assert any(v >= 200 for v in sent)


def test_policy_that_raises_gives_its_traceback():
    eng = sim_engine(BadPolicy("raise", at=1), mode="vlash")
    with pytest.raises(InferenceError, match="policy exploded"):
        eng.run(20)


class _BrokenStateRobot(CounterRobot):
    def __init__(self, bad):
        super().__init__()
        self.bad = bad

    def get_observation(self):
        if self.bad == "dim":
            return {features.STATE: np.zeros((1, 3))}
        if self.bad == "nan":
            return {features.STATE: np.array([[np.nan]])}
        return {"observation.other": np.zeros((1, 1))}


@pytest.mark.parametrize(
    "bad,match", [("dim", "shape"), ("nan", "NaN"), ("missing", "no 'observation.state'")]
)
def test_bad_robot_state(bad, match):
    with pytest.raises(ObservationError, match=match):
        sim_engine(EchoPolicy(), _BrokenStateRobot(bad), mode="sync").run(3)


def test_dimension_mismatch_policy_robot():
    with pytest.raises(ValueError, match="action dim"):
        sim_engine(EchoPolicy(dim=2), CounterRobot(), mode="sync")


def test_inference_slower_than_the_chunk_holds_and_counts():
    robot = CounterRobot()
    tl = sim_engine(EchoPolicy(), robot, delay=10, mode="vlash").run(30)
    reasons = tl.stall_reasons
    assert reasons.count("starved") > 0
    # every starved tick sent the hold action (zero delta), never an action past a chunk's end
    for r, a, idx in zip(reasons, robot.sent, tl.indices, strict=False):
        if r == "starved":
            assert float(a[0, 0]) == 0.0
        elif not r:
            assert 0 <= idx < 8


def test_inference_slower_than_the_chunk_stop():
    tl = sim_engine(EchoPolicy(), delay=10, mode="vlash", on_starvation="stop").run(40)
    assert tl.stopped and "starved" in tl.stopped
    assert len(tl.ticks) < 40


def test_thread_worker_hang_times_out():
    robot = CounterRobot()
    worker = ThreadWorker(BadPolicy("hang", at=0))
    eng = Engine(
        robot, worker, EngineConfig(mode="sync", inference_timeout_s=0.3), WallClock(fps=50)
    )
    t0 = time.perf_counter()
    with pytest.raises(InferenceTimeoutError):
        eng.run(200)
    assert time.perf_counter() - t0 < 3.0


def test_thread_worker_policy_raises():
    worker = ThreadWorker(BadPolicy("raise", at=0))
    eng = Engine(CounterRobot(), worker, EngineConfig(mode="vlash"), WallClock(fps=100))
    with pytest.raises(InferenceError, match="policy exploded"):
        eng.run(100)
    assert not worker._thread.is_alive()


def test_process_worker_dies_is_detected_and_cleaned_up():
    worker = ProcessWorker(BadPolicy("exit", at=1), num_threads=None)
    eng = Engine(CounterRobot(), worker, EngineConfig(mode="vlash"), WallClock(fps=100))
    t0 = time.perf_counter()
    with pytest.raises(WorkerDiedError, match="exit code 3"):
        eng.run(500)
    assert time.perf_counter() - t0 < 5.0
    assert not worker._proc.is_alive()


def test_process_worker_hang_is_killed():
    worker = ProcessWorker(BadPolicy("hang", at=0), num_threads=None)
    eng = Engine(
        CounterRobot(),
        worker,
        EngineConfig(mode="sync", inference_timeout_s=0.3),
        WallClock(fps=50),
    )
    with pytest.raises(InferenceTimeoutError):
        eng.run(500)
    assert not worker._proc.is_alive()


def test_process_worker_factory_that_fails():
    with pytest.raises(WorkerDiedError, match="no weights at /nowhere"):
        ProcessWorker(FailingFactory(), num_threads=None)


def test_sim_worker_with_wall_clock_is_refused():
    with pytest.raises(ValueError, match="SimClock"):
        Engine(CounterRobot(), SimulatedDelayWorker(EchoPolicy(), 1), EngineConfig(), WallClock())
    with pytest.raises(ValueError, match="SimClock"):
        Engine(CounterRobot(), ThreadWorker(SleepyPolicy()), EngineConfig(), SimClock())


class BoundedStepPolicy(EchoPolicy):
    """Delta actions of 0.8 in a space the env clips to [-1, 1]."""

    def __init__(self):
        super().__init__()
        from vlash.core.action_space import ActionSpace

        self._space = ActionSpace.delta(1, low=-1.0, high=1.0)

    def infer(self, observation, rtc=None):
        super().infer(observation, rtc)
        return np.full((observation[features.STATE].shape[0], self._h, 1), 0.8)


def test_a_quantized_chunk_beyond_the_action_bounds_is_refused_or_dropped():
    with pytest.raises(ChunkError, match="beyond the env's clip"):
        sim_engine(BoundedStepPolicy(), mode="vlash", quantization=2.0).run(12)
    robot = CounterRobot()
    tl = sim_engine(
        BoundedStepPolicy(), robot, mode="vlash", quantization=2.0, on_bad_chunk="drop"
    ).run(12)
    assert tl.dropped_chunks >= 1 and all(c == -1 for c in tl.chunk_ids)  # nothing executed
    np.testing.assert_array_equal(robot.state, 0.0)
    # q = 1 is within the bounds: the chunk runs
    assert sim_engine(BoundedStepPolicy(), mode="vlash").run(12).dropped_chunks == 0
