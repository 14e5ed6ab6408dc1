"""The interfaces the engine depends on, and nothing else: policy, robot, worker, clock.

The engine (`vlash.runtime.engine`) imports these protocols only, never a concrete worker,
clock or robot, so a new worker (a remote server, a GPU queue) or a new clock plugs in by
implementing the protocol:

    ChunkPolicy   observation (+ RTC guidance) -> action chunk [B, H, A]
    Robot         batched get_observation() / send_action(); optionally done(), inject_event()
    Worker        where inference runs: submit(request), poll(tick) -> results, close()
    Clock         when ticks happen: wait_tick(tick) -> seconds since start
    Corrector     optional, on the control thread every tick: the base chunk's action for
                  this tick -> the action executed (A2C2's residual head)

Policies, robots and workers live elsewhere (`vlash.policies`, `vlash.sim`,
`vlash.runtime.adapters`, `vlash.runtime.workers`); everything here is pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, get_args, runtime_checkable

import numpy as np

from vlash.core.action_space import ActionSpace

Observation = Mapping[str, Any]
"""Batched observation: arrays with a leading batch dim; ``task`` may be a list of strings."""
PrefixUse = Literal["guidance", "prefix"]
"""How a policy uses `RTCGuidance`: "guidance" inpaints the frozen prefix at inference time
(RTC, BID); "prefix" feeds the first `delay` actions to the model as a clean action prefix
(training-time RTC, `vlash.core.rtc_train`: no guidance, no extra cost)."""
PREFIX_USES: tuple[PrefixUse, ...] = get_args(PrefixUse)


# ---- policy ---------------------------------------------------------------------------


@dataclass(frozen=True)
class RTCGuidance:
    """What real-time chunking (Black et al.) needs to inpaint the frozen prefix.

    prev_actions: [B, H, A] the previous chunk's actions aligned to the new chunk's indices
        (index i = the action the robot will execute i ticks after this inference started);
        positions the previous chunk does not cover are zero and `num_valid` excludes them.
    num_valid: how many leading positions of `prev_actions` come from the previous chunk.
    delay: d, the actions that execute before the new chunk can take over (frozen prefix).
    execution_horizon: s, the actions executed from each chunk; weights vanish for i >= H - s.
    use: `PrefixUse`. "prefix" (modes rtc_train / vlash_rtc_train): the policy conditions on
        prev_actions[:, :delay] (the pending actions) as clean tokens; needs a policy with
        `supports_prefix` (trained with training-time RTC).
    """

    prev_actions: np.ndarray
    num_valid: int
    delay: int
    execution_horizon: int
    use: PrefixUse = "guidance"

    def __post_init__(self) -> None:
        if self.use not in PREFIX_USES:
            raise ValueError(f"unknown RTCGuidance.use {self.use!r}; valid: {list(PREFIX_USES)}")

    @property
    def prefix(self) -> np.ndarray:
        """[B, d, A] the pending actions a prefix-conditioned policy is given (d = delay,
        at most num_valid)."""
        return np.asarray(self.prev_actions)[:, : min(self.delay, self.num_valid)]


@runtime_checkable
class ChunkPolicy(Protocol):
    """Anything that predicts action chunks. The engine decides which state is put under
    ``observation.state`` (current or rolled forward); the policy never needs to know which
    mode runs it, except RTC, which also passes `RTCGuidance`. `infer` may be called from a
    worker thread or process.

    Optional attribute ``supports_prefix`` (bool, default False when absent): the policy
    conditions on a clean action prefix (``RTCGuidance(use="prefix")``, training-time RTC);
    modes rtc_train and vlash_rtc_train need it."""

    @property
    def horizon(self) -> int:
        """H, the number of actions in a chunk."""
        ...

    @property
    def action_space(self) -> ActionSpace: ...

    @property
    def supports_rtc(self) -> bool: ...

    def infer(self, observation: Observation, rtc: RTCGuidance | None = None) -> np.ndarray:
        """Return a chunk [B, H, A] for a batched observation."""
        ...


@runtime_checkable
class StagedChunkPolicy(Protocol):
    """Optional capability of a ChunkPolicy: the same chunk as `infer`, and the seconds each
    stage of the call took, in execution order (e.g. ``preprocess``, ``inference``,
    ``postprocess``). Workers use it when present (`InferenceResult.stages`), for per-stage
    latency breakdowns; a policy without it is timed as one call."""

    def infer_staged(
        self, observation: Observation, rtc: RTCGuidance | None = None
    ) -> tuple[np.ndarray, Mapping[str, float]]: ...


@dataclass(frozen=True)
class PolicySpec:
    """What the engine needs to know of a policy without holding it (it may live in another
    process or on another machine)."""

    horizon: int
    action_space: ActionSpace
    supports_rtc: bool
    supports_prefix: bool = False
    """The policy conditions on a clean action prefix (training-time RTC)."""

    @classmethod
    def of(cls, policy: ChunkPolicy) -> PolicySpec:
        return cls(
            int(policy.horizon),
            policy.action_space,
            bool(policy.supports_rtc),
            bool(getattr(policy, "supports_prefix", False)),
        )


# ---- robot ----------------------------------------------------------------------------


@runtime_checkable
class Robot(Protocol):
    """Every robot is batched: a real robot is a batch of one (`vlash.runtime.adapters`), a
    simulator steps many environments in lockstep. Arrays have a leading batch dim B."""

    @property
    def num_envs(self) -> int: ...

    @property
    def action_space(self) -> ActionSpace: ...

    def reset(self, seed: int | None = None) -> None: ...

    def get_observation(self) -> dict[str, Any]:
        """Batched observation; must contain ``observation.state`` [B, S]."""
        ...

    def send_action(self, action: np.ndarray) -> None:
        """Execute one action [B, A] (one control tick)."""
        ...


@runtime_checkable
class Episodic(Protocol):
    """Optional: robots whose episodes end (the engine stops when every env is done)."""

    def done(self) -> np.ndarray: ...


@runtime_checkable
class Eventful(Protocol):
    """Optional: robots that can inject an environment event (for reaction-latency metrics),
    e.g. a target that jumps. The engine calls it at configured ticks."""

    def inject_event(self) -> None: ...


# ---- worker ---------------------------------------------------------------------------


@dataclass(frozen=True)
class InferenceRequest:
    request_id: int
    tick: int
    observation: Observation
    rtc: RTCGuidance | None = None


@dataclass(frozen=True)
class InferenceResult:
    request_id: int
    chunk: np.ndarray | None
    error: str | None
    """The policy's traceback when it raised (then `chunk` is None)."""
    started_s: float
    """perf_counter() when the policy call started (same clock in every process on Linux)."""
    finished_s: float
    stages: Mapping[str, float] = field(default_factory=dict)
    """Seconds per stage of the call, in order, when the policy is a `StagedChunkPolicy`
    (empty otherwise)."""

    @property
    def compute_s(self) -> float:
        return self.finished_s - self.started_s


@runtime_checkable
class Worker(Protocol):
    """Where inference runs. `submit` and `poll` never block the control loop for longer
    than a queue operation; `close` is always called when a run ends.

    `simulated_delay_steps`: a worker whose results are released a fixed number of ticks
    after submission (deterministic, for a simulated clock) says how many; a worker whose
    latency is whatever the computation takes (thread, process, remote) returns None, and
    the engine measures the delay instead."""

    @property
    def spec(self) -> PolicySpec: ...

    @property
    def simulated_delay_steps(self) -> int | None: ...

    def submit(self, request: InferenceRequest) -> None: ...

    def poll(self, tick: int) -> list[InferenceResult]:
        """Finished results, without blocking (may raise WorkerDiedError)."""
        ...

    def close(self) -> None: ...


# ---- corrector ------------------------------------------------------------------------


@dataclass(frozen=True)
class CorrectionInput:
    """What a per-tick corrector sees (A2C2, Sendai et al. 2025): the newest observation,
    the base chunk that owns this tick and the index of this tick's action in it, and the
    observation that chunk was planned from (the policy's conditioning: its input features)."""

    observation: Observation
    """This tick's batched observation (``observation.state`` [B, S], ...)."""
    chunk: np.ndarray
    """[B, H, A] the base chunk that owns this tick."""
    index: int
    """Index of this tick's base action in `chunk` (the engine executes chunk[:, index])."""
    chunk_observation: Observation
    """The observation handed to the policy for `chunk` (state as the mode conditioned it)."""

    @property
    def base_action(self) -> np.ndarray:
        return np.asarray(self.chunk)[:, self.index]


@runtime_checkable
class Corrector(Protocol):
    """Runs on the control thread at every tick a chunk covers, so its cost is on the tick
    budget; returns the action [B, A] to execute instead of the base action. The engine
    validates it: a wrong shape is an error, a non-finite row executes the base action."""

    def correct(self, inp: CorrectionInput) -> np.ndarray: ...


# ---- clock ----------------------------------------------------------------------------


@runtime_checkable
class Clock(Protocol):
    """When ticks happen. A real-time clock sleeps until each tick is due; a simulated one
    returns at once (inference delay then comes from the worker)."""

    @property
    def real_time(self) -> bool: ...

    @property
    def period_s(self) -> float: ...

    @property
    def overruns(self) -> int:
        """Ticks that started more than one period late (0 for a simulated clock)."""
        ...

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def wait_tick(self, tick: int) -> float:
        """Block until `tick` is due; return its time in seconds since start."""
        ...
