"""Engine settings a deployment needs: the delay estimate as a windowed percentile without
warm-up calls, policy-error retries, the chosen trained offset, and a reused worker."""

from __future__ import annotations

import time
from collections import deque

import pytest

from vlash.runtime.clock import SimClock, WallClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.errors import InferenceError
from vlash.runtime.workers import SimulatedDelayWorker, ThreadWorker

from .helpers import CounterRobot, EchoPolicy


def test_delay_estimate_is_a_percentile_of_the_window():
    worker = ThreadWorker(EchoPolicy())
    try:
        cfg = EngineConfig(mode="naive", latency_percentile=50)
        eng = Engine(CounterRobot(), worker, cfg, WallClock(50))
        assert eng._delay_estimate(deque([1, 5, 2, 2, 2]))[0] == 2
        eng.config = EngineConfig(mode="naive")  # 100: the max, as before
        assert eng._delay_estimate(deque([1, 5, 2, 2, 2]))[0] == 5
        assert eng._delay_estimate(deque())[0] == 1  # initial_delay_steps
    finally:
        worker.close()
    with pytest.raises(ValueError, match="latency_percentile"):
        EngineConfig(latency_percentile=101)


class SlowFirst(EchoPolicy):
    """The first call takes 0.2 s (warm-up), the others none."""

    def infer(self, observation, rtc=None):
        if not self.calls:
            time.sleep(0.2)
        return super().infer(observation, rtc)


@pytest.mark.parametrize("warmup", [0, 1])
def test_warm_up_delays_are_left_out_of_the_estimate(warmup):
    cfg = EngineConfig(mode="vlash", execution_horizon=2, latency_warmup=warmup)
    tl = Engine(CounterRobot(), ThreadWorker(SlowFirst()), cfg, WallClock(50)).run(24)
    assert tl.inferences[0].delay_ticks >= 8  # 0.2 s at 50 Hz
    later = tl.inferences[1].delay_estimate
    assert later >= 8 if warmup == 0 else later <= 3


class FailsFrom(EchoPolicy):
    def __init__(self, first: int, count: int):
        super().__init__()
        self.first, self.count = first, count

    def infer(self, observation, rtc=None):
        out = super().infer(observation, rtc)
        if self.first <= len(self.calls) - 1 < self.first + self.count:
            raise RuntimeError("policy exploded")
        return out


def test_policy_errors_are_retried_on_the_next_observation():
    cfg = EngineConfig(mode="vlash", execution_horizon=4, inference_retries=2)
    tl = Engine(CounterRobot(), SimulatedDelayWorker(FailsFrom(1, 2), 1), cfg, SimClock()).run(30)
    assert tl.failed_inferences == 2 and len(tl.ticks) == 30
    status = [r.status for r in tl.inferences]
    assert status[1:3] == ["failed", "failed"] and status[3] == "ok"
    assert tl.inferences[2].start_tick == tl.inferences[1].end_tick  # retried at once


def test_policy_errors_past_the_retries_stop_the_run_with_its_timeline():
    cfg = EngineConfig(mode="sync", execution_horizon=4, inference_retries=2)
    eng = Engine(CounterRobot(), SimulatedDelayWorker(FailsFrom(1, 99), 1), cfg, SimClock())
    with pytest.raises(InferenceError, match="policy exploded"):
        eng.run(50)
    assert eng.timeline is not None and eng.timeline.failed_inferences == 2


def test_the_chosen_trained_offset_is_recorded():
    cfg = EngineConfig(mode="vlash", execution_horizon=4, trained_offsets=(0, 2, 4))
    tl = Engine(CounterRobot(), SimulatedDelayWorker(EchoPolicy(), 3), cfg, SimClock()).run(12)
    assert {r.offset for r in tl.inferences} == {4} and tl.inferences[0].delay_estimate == 4
    naive = EngineConfig(mode="naive", execution_horizon=4, trained_offsets=(0, 2, 4))
    tl = Engine(CounterRobot(), SimulatedDelayWorker(EchoPolicy(), 3), naive, SimClock()).run(12)
    assert {r.offset for r in tl.inferences} == {None}


class CountingWorker(SimulatedDelayWorker):
    closes = 0

    def close(self) -> None:
        self.closes += 1
        super().close()


def test_a_worker_the_engine_does_not_own_is_drained_not_closed():
    worker = CountingWorker(EchoPolicy(), 3)
    for _ in range(2):
        eng = Engine(
            CounterRobot(), worker, EngineConfig(mode="sync"), SimClock(), owns_worker=False
        )
        tl = eng.run(8)  # ends with an inference in flight (started at tick 7)
        assert tl.inferences[-1].status == "in_flight"
        assert worker.closes == 0 and worker._pending == []
    Engine(CounterRobot(), worker, EngineConfig(mode="sync"), SimClock()).run(5)
    assert worker.closes == 1
