"""Real background inference under the wall clock (short runs: timing is noisy here)."""

import numpy as np

from vlash.runtime.clock import WallClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.workers import ProcessWorker, ThreadWorker
from vlash.sim.reacher import JointReacher, TrackingPolicy

from .helpers import CounterRobot, SleepyPolicy


def test_thread_worker_measures_delay_and_vlash_adapts():
    # 45 ms inference at 50 Hz: every inference lands >= 3 ticks after it started.
    robot = CounterRobot()
    eng = Engine(
        robot,
        ThreadWorker(SleepyPolicy(0.045)),
        EngineConfig(mode="vlash", execution_horizon=4),
        WallClock(fps=50),
    )
    tl = eng.run(40)
    done = [r for r in tl.inferences if r.end_tick is not None]
    assert len(done) >= 4
    assert all(r.delay_ticks >= 3 for r in done)
    assert all(r.compute_s >= 0.045 for r in done)
    # the estimate used for the roll-forward follows the measurements
    assert tl.inferences[-1].delay_estimate >= 3
    assert all(r.pending == min(r.delay_estimate, 8) for r in tl.inferences[2:])
    # no action ever came from past a chunk's end
    assert all(0 <= i < 8 for i, r in zip(tl.indices, tl.stall_reasons, strict=True) if not r)
    m = tl.metrics()
    assert m["jitter_p99_ms"] is not None and m["latency_ms_mean"] >= 45


def test_process_worker_runs_reacher_with_rtc_guidance():
    # RTC sends the most across the pipe (observation + guidance); the other modes share the path.
    robot = JointReacher(1, seed=0)
    worker = ProcessWorker(TrackingPolicy(compute_s=0.03), num_threads=None)
    cfg = EngineConfig(mode="rtc", execution_horizon=3)
    tl = Engine(robot, worker, cfg, WallClock(fps=50)).run(40)
    assert not worker._proc.is_alive()
    ok = [r for r in tl.inferences if r.status == "ok"]
    assert len(ok) >= 5
    assert all(r.delay_ticks >= 2 for r in ok)  # 30 ms at 20 ms per tick
    assert np.isfinite(robot.tracking_error())


def test_realtime_clock_runs_fifo_and_restores_policy():
    import os

    class PolicyProbe(CounterRobot):
        def get_observation(self):
            self.seen = os.sched_getscheduler(0)
            return super().get_observation()

    before = os.sched_getscheduler(0)
    robot = PolicyProbe()
    clock = WallClock(fps=100, realtime=True)
    Engine(robot, ThreadWorker(SleepyPolicy(0.0)), EngineConfig(mode="vlash"), clock).run(5)
    assert os.sched_getscheduler(0) == before
    if clock.realtime_used:  # root / CAP_SYS_NICE
        assert robot.seen == os.SCHED_FIFO
    else:
        assert robot.seen == before
