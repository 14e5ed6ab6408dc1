"""Variable inference latency under the simulated clock: the draws, the engine measuring them
(its windowed percentile is the delay it plans with, VLASH's offset chosen from it), and the
same draws for every method at a point."""

from __future__ import annotations

import numpy as np
import pytest

from vlash.core.offsets import select_offset_steps
from vlash.runtime.clock import SimClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.workers import SimulatedDelayWorker
from vlash.sim import latency
from vlash.sim.reacher import JointReacher, TrackingPolicy


def _draws(model: str, delay: int, seed: int, n: int = 4000, cap: int = 8) -> np.ndarray:
    s = latency.sampler(model, delay, seed, cap)
    assert s is not None
    return np.array([s() for _ in range(n)])


def test_fixed_is_no_sampler_and_unknown_models_list_the_valid_ones():
    assert latency.sampler("fixed", 3, 0, 8) is None
    with pytest.raises(ValueError, match="valid"):
        latency.sampler("gamma", 3, 0, 8)


def test_lognormal_is_heavy_tailed_around_the_nominal_delay():
    d = _draws("lognormal", 4, seed=0, cap=64)
    assert abs(d.mean() - 4) < 0.25  # mean Δ (rounding shifts it a little)
    assert np.percentile(d, 99) >= 2.5 * 4 * 0.9 and d.min() >= 0
    assert _draws("lognormal", 4, seed=0, cap=6).max() == 6  # clipped


def test_spike_is_the_nominal_delay_with_rare_triples():
    d = _draws("spike", 3, seed=1)
    assert set(np.unique(d)) == {3, 8}  # 9 clipped to the cap 8
    assert abs((d == 8).mean() - latency.SPIKE_P) < 0.02
    assert set(np.unique(_draws("spike", 0, seed=1))) == {0, 2}


def test_trace_replays_the_recorded_times_scaled_to_the_nominal_delay(tmp_path, monkeypatch):
    import json

    times = [50.0] * 30 + [150.0] * 2  # median 50: Δ, and two slow requests of 3Δ
    path = tmp_path / "trace.json"
    path.write_text(json.dumps({"round_trips_ms": times}))
    read = latency.trace_times.__wrapped__  # the uncached reader
    monkeypatch.setattr(latency, "trace_times", lambda: read(path))
    d = _draws("trace", 4, seed=0, n=320, cap=64)
    assert set(np.unique(d)) == {4, 12} and (d == 12).sum() == 20  # 10 passes of the trace
    assert _draws("trace", 4, seed=0, cap=6).max() == 6  # clipped
    path.write_text(json.dumps({"round_trips_ms": [1.0] * 3}))
    with pytest.raises(ValueError, match="at least 16"):
        read(path)


def test_the_shipped_trace_is_a_real_recording():
    times = latency.trace_times()
    assert len(times) >= 100 and np.median(times) == pytest.approx(1.0)
    d = _draws("trace", 4, seed=3, cap=64)
    assert d.min() >= 1 and d.max() > 4  # slower requests than the median exist


def test_draws_depend_on_the_point_seed_only():
    np.testing.assert_array_equal(_draws("lognormal", 2, 7), _draws("lognormal", 2, 7))
    assert not np.array_equal(_draws("lognormal", 2, 7), _draws("lognormal", 2, 8))


@pytest.mark.parametrize("mode", ["naive", "vlash"])
def test_engine_plans_with_its_measured_percentile_and_vlash_picks_the_offset(mode):
    draws = latency.sampler("lognormal", 3, seed=4, max_delay=7)
    worker = SimulatedDelayWorker(TrackingPolicy(), 3, draws)
    assert worker.simulated_delay_steps is None  # the engine must measure
    offsets = (0, 1, 2, 3, 4, 5)
    cfg = EngineConfig(
        mode=mode,
        execution_horizon=1,
        latency_window=4,
        latency_percentile=100.0,
        initial_delay_steps=3,
        trained_offsets=offsets if mode == "vlash" else None,
    )
    engine = Engine(JointReacher(num_envs=2), worker, cfg, SimClock(fps=50))
    tl = engine.run(200, seed=0)
    recs = [r for r in tl.inferences if r.end_tick is not None]
    assert len(recs) > 20
    measured = [r.end_tick - r.start_tick for r in recs]
    assert measured == worker.delays[: len(measured)]  # the engine saw the draws' delays
    assert len(set(measured)) > 2
    for i, r in enumerate(recs):
        window = [m for j, m in enumerate(measured[:i]) if recs[j].end_tick <= r.start_tick][-4:]
        want = max(window) if window else 3
        if mode == "vlash":
            assert r.offset == select_offset_steps(want, offsets).offset
            assert r.delay_estimate == r.offset
        else:
            assert r.delay_estimate == want


def test_a_negative_draw_is_refused():
    worker = SimulatedDelayWorker(TrackingPolicy(), 1, lambda: -1)
    engine = Engine(
        JointReacher(num_envs=1),
        worker,
        EngineConfig(mode="naive", execution_horizon=1),
        SimClock(fps=50),
    )
    with pytest.raises(ValueError, match="drew -1"):
        engine.run(5, seed=0)
