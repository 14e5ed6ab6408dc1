import numpy as np

from vlash.runtime.clock import SimClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.plot import plot_timelines
from vlash.runtime.workers import SimulatedDelayWorker

from .helpers import CounterRobot, EchoPolicy


def run(mode, *, kind="delta", events=(), trigger="period", ticks=12):
    robot = CounterRobot(kind=kind)
    eng = Engine(
        robot,
        SimulatedDelayWorker(EchoPolicy(kind=kind), 2),
        EngineConfig(mode=mode, execution_horizon=4, trigger=trigger),
        SimClock(),
    )
    return eng.run(ticks, events=events), robot


def test_boundary_discontinuity_counts_jumps_at_chunk_switches():
    tl, _ = run("naive", kind="absolute")
    # executed: 2,3,4,5 | 102..105 | 202,203 -> switch jumps of 97, within-chunk steps of 1
    assert tl.boundary_discontinuity() == (97.0, 1.0)


def test_reaction_latency_to_injected_event():
    sync, robot = run("sync", events=[5], ticks=14)
    assert robot.events == 1 and sync.events == [5]
    assert sync.reaction_ticks() == [3]  # inference at 6 (chunk 0 done), acts at 8
    vl, _ = run("vlash", events=[5], ticks=14)
    assert vl.reaction_ticks() == [5]  # next periodic inference at 8, acts at 10
    b2b, _ = run("vlash", events=[5], trigger="back_to_back", ticks=14)
    assert b2b.reaction_ticks() == [3]  # inference at 6, acts at 8
    assert b2b.metrics()["reaction_ms_mean"] == 3 * 20.0


def test_stalls_and_jerk():
    tl, _ = run("sync")
    m = tl.metrics()
    assert m["stall_ticks_by_reason"] == {"warmup": 2, "sync_wait": 2, "starved": 0}
    assert m["jitter_p99_ms"] is None  # simulated clock
    ramp, _ = run("vlash")
    # EchoPolicy delta actions 0,1,2,3 per chunk: state is piecewise quadratic -> finite jerk
    assert np.isfinite(ramp.jerk_rms())


def test_timeline_plot_is_written(tmp_path):
    tls = {m: run(m, kind="absolute")[0] for m in ("sync", "naive", "vlash")}
    out = plot_timelines(tls, tmp_path / "t.png")
    assert out.exists() and out.stat().st_size > 10_000
