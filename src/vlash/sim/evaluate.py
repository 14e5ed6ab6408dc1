"""Success of a chunk policy on a batched task, run by the runtime engine.

There is one copy of the chunk bookkeeping in vlash: `vlash.runtime.engine`. Evaluations
(expert analysis, tests, `vlash bench delays`) build an `Engine` under the simulated clock,
where inference takes exactly `delay` ticks, and read `task.success()` at the end:

    sync  (delay 0):  infer on the current observation, execute K actions, repeat.
    naive (delay d):  the chunk is planned from an observation d ticks old; its first d
                      actions are in the past, ticks execute chunk[d : d+K].
    vlash (delay d):  the robot state is rolled forward over the d pending actions, the world
                      part of the observation stays as observed; ticks execute chunk[0 : K].
    rtc   (delay d):  like naive, with the previous chunk as the frozen prefix.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vlash.core.rollforward import StateEstimator
from vlash.runtime.clock import SimClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.interfaces import ChunkPolicy, Corrector
from vlash.runtime.modes import ModeName
from vlash.runtime.timeline import Timeline
from vlash.runtime.workers import SimulatedDelayWorker
from vlash.sim.tasks.base import ArmTask


def run_engine(
    task: ArmTask,
    policy: ChunkPolicy,
    *,
    mode: ModeName = "sync",
    delay: int = 0,
    execution_horizon: int = 1,
    seed: int | None = None,
    trained_offsets: tuple[int, ...] | None = None,
    estimator: StateEstimator | None = None,
    corrector: Corrector | None = None,
    delay_sampler: Callable[[], int] | None = None,
    latency_window: int = 16,
    latency_percentile: float = 90.0,
) -> tuple[np.ndarray, Timeline]:
    """Reset `task` (with `seed`), run every env to the end under the engine; returns
    (success [B] bool, the engine's timeline). `estimator`: the vlash roll-forward (None:
    the action space's analytic one; e.g. a simulator copy, `vlash.sim.rollforward`).
    `corrector`: a per-tick corrector (A2C2) on top of the mode. `delay_sampler`: each
    inference's delay drawn from it (`vlash.sim.latency`); the engine then plans with the
    `latency_percentile` of its last `latency_window` measured delays (`vlash run`'s
    defaults), starting from `delay`."""
    if mode == "sync" and delay != 0:
        raise ValueError(f"sync runs at delay 0 (the robot waits for inference), got {delay}")
    engine = Engine(
        task,
        SimulatedDelayWorker(policy, delay, delay_sampler),
        EngineConfig(
            mode=mode,
            execution_horizon=execution_horizon,
            trained_offsets=trained_offsets,
            record_states=False,
            latency_window=latency_window,
            latency_percentile=latency_percentile,
            initial_delay_steps=delay,
        ),
        SimClock(fps=1.0 / task.config.dt),
        estimator=estimator,
        corrector=corrector,
    )
    # every tick (stalls included) advances the world; episodes end after episode_steps
    timeline = engine.run(task.config.episode_steps + 1, seed=seed)
    if not task.done().all():
        raise RuntimeError(f"{task.name}: episodes still running after the engine stopped")
    return task.success(), timeline


def success_rate(task: ArmTask, policy: ChunkPolicy, **kw) -> float:
    """Mean success over the task's envs (see `run_engine`)."""
    return float(run_engine(task, policy, **kw)[0].mean())
