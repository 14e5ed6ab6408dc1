"""Inference latency that varies per call, for the simulated clock (`vlash bench delays
--latency_models`): the delay of each inference, in ticks, drawn from a distribution whose
mean is the point's nominal Δ. The engine does not see the draw; it plans with its windowed
percentile of the delays it measured (`EngineConfig.latency_window`/`latency_percentile`),
as on a real robot, and VLASH picks its trained offset from that estimate.

    fixed      every inference takes exactly Δ ticks (the paper's and the study's protocol)
    lognormal  Δ · exp(σZ - σ²/2), σ = 0.5, rounded: a heavy right tail (p99 ≈ 2.9 Δ)
    spike      Δ with probability 0.9, else 3Δ (at least 2): rare stalls (a GC pause, a
               network retry) on an otherwise steady server
    trace      a recorded server's per-request times (`vlash bench serve --trace`, shipped
               in assets/latency/serve_trace.json) in their recorded order from a seeded
               start, each scaled by Δ / the trace's median: the shape of a real remote
               stack's latency (bursts, slow spells) around the point's Δ

Draws come from a generator seeded by the point, so the i-th inference of every method at
a point takes the same time.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Literal, get_args

import numpy as np

LatencyModel = Literal["fixed", "lognormal", "spike", "trace"]
LATENCY_MODELS: tuple[LatencyModel, ...] = get_args(LatencyModel)
LOGNORMAL_SIGMA = 0.5
SPIKE_P, SPIKE_FACTOR = 0.1, 3

DelaySampler = Callable[[], int]
TRACE = Path(__file__).resolve().parents[1] / "assets" / "latency" / "serve_trace.json"
"""The recorded trace (`vlash bench serve --trace`)."""


@functools.cache
def trace_times(path: Path = TRACE) -> np.ndarray:
    """The trace's round trips (ms) over their median; ValueError if it has fewer than 16."""
    times = np.asarray(json.loads(path.read_text())["round_trips_ms"], dtype=np.float64)
    if times.size < 16 or not np.isfinite(times).all() or (times <= 0).any():
        raise ValueError(f"{path}: needs at least 16 positive round trips, got {times.size}")
    return times / np.median(times)


def sampler(model: str, delay: int, seed: int, max_delay: int) -> DelaySampler | None:
    """Per-inference delays of `model` around `delay` (None for fixed), clipped to
    [0, max_delay]; ValueError names the valid models."""
    if model not in LATENCY_MODELS:
        raise ValueError(f"unknown latency model {model!r}; valid: {list(LATENCY_MODELS)}")
    if model == "fixed":
        return None
    rng = np.random.default_rng([seed, 104729])

    def lognormal() -> int:
        z = rng.standard_normal()
        return int(
            np.clip(
                round(delay * np.exp(LOGNORMAL_SIGMA * z - LOGNORMAL_SIGMA**2 / 2)), 0, max_delay
            )
        )

    def spike() -> int:
        hit = rng.random() < SPIKE_P
        return int(min(max(SPIKE_FACTOR * delay, 2) if hit else delay, max_delay))

    if model == "trace":
        times = trace_times()
        at = [int(rng.integers(len(times)))]

        def trace() -> int:
            i = at[0] % len(times)
            at[0] += 1
            return int(np.clip(round(delay * times[i]), 0, max_delay))

        return trace
    return lognormal if model == "lognormal" else spike
