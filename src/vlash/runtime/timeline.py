"""What happened at every tick, and the metrics computed from it.

The timeline is the single source of truth for benchmarks and plots: which chunk and
index executed at each tick (or why nothing did), when each inference started and landed,
and which state it was conditioned on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

StallReason = Literal["", "warmup", "sync_wait", "starved"]
"""Why no chunk action ran at a tick ("" = an action ran): before the first chunk, the
sync mode waiting by design, or no chunk covering the tick."""
InferenceStatus = Literal["in_flight", "ok", "dropped", "failed"]


@dataclass
class InferenceRecord:
    request_id: int
    start_tick: int
    start_s: float
    conditioned_state: np.ndarray | None
    """[B, S] the state the policy saw (rolled forward under VLASH)."""
    observed_state: np.ndarray | None
    """[B, S] the robot state measured at the start tick."""
    pending: int
    """Pending actions rolled forward (VLASH), else 0."""
    delay_estimate: int
    offset_report: str | None = None
    """Set when the delay exceeded every trained offset (the policy runs out of range)."""
    offset: int | None = None
    """VLASH with trained offsets: the trained offset chosen for the delay estimate."""
    end_tick: int | None = None
    compute_s: float | None = None
    """Time inside policy.infer."""
    latency_s: float | None = None
    """Submit -> landed in the control loop (includes transport and tick quantization)."""
    status: InferenceStatus = "in_flight"
    capture_s: float | None = None
    """Wall time robot.get_observation took at the start tick (the capture stage)."""
    dispatch_s: float | None = None
    """Observation returned -> policy call started: conditioning, queueing, transport."""
    stages: dict[str, float] = field(default_factory=dict)
    """Seconds per stage inside the policy call, in order, when the policy reports them
    (`StagedChunkPolicy`); empty otherwise."""
    to_first_action_s: float | None = None
    """Wall clock: policy call returned -> its chunk's first action sent to the robot
    (transport back, the wait for the next tick, any planned hand-over). None under the
    simulated clock, where the release tick is fixed by the worker."""

    @property
    def delay_ticks(self) -> int | None:
        return None if self.end_tick is None else self.end_tick - self.start_tick

    def stage_seconds(self) -> dict[str, float]:
        """The inference's stages in order, seconds each: capture, dispatch, the policy's own
        stages (or ``inference`` for the whole call), to_first_action; stages not measured
        are left out."""
        out: dict[str, float] = {}
        if self.capture_s is not None:
            out["capture"] = self.capture_s
        if self.dispatch_s is not None:
            out["dispatch"] = self.dispatch_s
        if self.stages:
            out.update(self.stages)
        elif self.compute_s is not None:
            out["inference"] = self.compute_s
        if self.to_first_action_s is not None:
            out["to_first_action"] = self.to_first_action_s
        return out


@dataclass
class RollForwardCheck:
    """The roll-forward monitor's comparison for one chunk (`vlash.runtime.monitor`): at the
    tick the chunk was planned to start, the state it was conditioned on vs the state the
    robot reported."""

    request_id: int
    start_tick: int
    """The tick the inference started (and the roll-forward began)."""
    tick: int
    """start_tick + pending: the tick the rolled-forward state predicts."""
    error: np.ndarray
    """[B, S] reported - predicted state."""
    motion: np.ndarray
    """[B, S] reported state - the state measured at start_tick (what no roll-forward errs by)."""
    active: np.ndarray
    """[B] envs counted (an env whose episode ended in between is not)."""


def rollforward_relative_error(
    checks: list[RollForwardCheck], atol: float = 1e-6, floor: np.ndarray | float = 0.0
) -> np.ndarray | None:
    """Per state dim, rms(error) / (max(rms(motion), floor) + atol) over `checks` and their
    active envs: 0 is a perfect roll-forward, 1 is as wrong as not rolling forward at all.
    None: no check with an active env. `floor`: the least motion a dim is judged against
    (the monitor's `motion_floor`)."""
    errs = [c.error[c.active] for c in checks if c.active.any()]
    if not errs:
        return None
    err = np.concatenate(errs)
    motion = np.concatenate([c.motion[c.active] for c in checks if c.active.any()])
    rms_motion = np.sqrt(np.mean(motion**2, axis=0))
    return np.sqrt(np.mean(err**2, axis=0)) / (np.maximum(rms_motion, floor) + atol)


@dataclass
class Timeline:
    mode: str
    period_s: float
    real_time: bool
    execution_horizon: int
    horizon: int
    ticks: list[int] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)
    chunk_ids: list[int] = field(default_factory=list)
    indices: list[int] = field(default_factory=list)
    stall_reasons: list[StallReason] = field(default_factory=list)
    actions: list[np.ndarray | None] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)
    capture_s: list[float] = field(default_factory=list)
    """Wall time robot.get_observation took at each tick."""
    inferences: list[InferenceRecord] = field(default_factory=list)
    events: list[int] = field(default_factory=list)
    stopped: str | None = None
    dropped_chunks: int = 0
    failed_inferences: int = 0
    """Inferences whose policy call raised and that were retried (EngineConfig.inference_retries)."""
    overruns: int = 0
    rollforward_checks: list[RollForwardCheck] = field(default_factory=list)
    """One per rolled-forward chunk whose predicted tick was reached (the monitor)."""
    rollforward_dims: tuple[int, ...] = ()
    """The state dims the monitor judges (those the roll-forward predicts)."""
    rollforward_warning: str | None = None
    """Set when the monitor found the roll-forward off (first occurrence)."""
    corrector_s: list[float] = field(default_factory=list)
    """Seconds the per-tick corrector took, one per corrected tick (A2C2)."""
    corrections_rejected: int = 0
    """Env-ticks where the corrector's action was not finite (the base action ran)."""

    def record_tick(
        self,
        tick: int,
        t: float,
        chunk_id: int,
        index: int,
        stall: StallReason,
        action: np.ndarray | None,
        state: np.ndarray,
    ) -> None:
        self.ticks.append(tick)
        self.times_s.append(t)
        self.chunk_ids.append(chunk_id)
        self.indices.append(index)
        self.stall_reasons.append(stall)
        self.actions.append(None if action is None else np.array(action, dtype=np.float64))
        self.states.append(state)

    # --- views ---------------------------------------------------------------------
    def executed(self) -> list[tuple[int, int]]:
        """(chunk_id, index) per tick; (-1, -1) for a stall. Handy for exact-timeline tests."""
        return list(zip(self.chunk_ids, self.indices, strict=True))

    def action_array(self) -> np.ndarray:
        """[T, B, A] executed actions (hold actions at stalls)."""
        return np.stack([a for a in self.actions if a is not None])

    def state_array(self) -> np.ndarray:
        """[T, B, S] robot states observed at each tick."""
        return np.stack(self.states)

    # --- metrics -------------------------------------------------------------------
    def stall_ticks(self) -> dict[str, int]:
        out = {"warmup": 0, "sync_wait": 0, "starved": 0}
        for r in self.stall_reasons:
            if r:
                out[r] += 1
        return out

    def boundary_discontinuity(self) -> tuple[float, float]:
        """(mean |a_u - a_prev| at chunk switches, same within chunks), batch-averaged L2,
        between consecutive executed (non-stall) actions."""
        prev_a, prev_c = None, None
        switch: list[float] = []
        within: list[float] = []
        for c, a in zip(self.chunk_ids, self.actions, strict=True):
            if c < 0 or a is None:
                continue
            if prev_a is not None:
                step = float(np.linalg.norm(a - prev_a, axis=-1).mean())
                (switch if c != prev_c else within).append(step)
            prev_a, prev_c = a, c
        return (
            float(np.mean(switch)) if switch else float("nan"),
            float(np.mean(within)) if within else float("nan"),
        )

    def jerk_rms(self) -> float:
        """RMS third time-derivative of the observed robot state (units/s^3)."""
        if len(self.states) < 4:
            return float("nan")
        s = self.state_array()
        j = np.diff(s, n=3, axis=0) / self.period_s**3
        return float(np.sqrt(np.mean(j**2)))

    def jitter_ms(self) -> tuple[float, float] | None:
        """(p50, p99) of |tick interval - period| in ms; None under the simulated clock."""
        if not self.real_time or len(self.times_s) < 3:
            return None
        dev = np.abs(np.diff(self.times_s) - self.period_s) * 1e3
        return float(np.percentile(dev, 50)), float(np.percentile(dev, 99))

    def first_executed_ticks(self) -> dict[int, int]:
        """chunk id -> the tick its first action executed (chunks that never ran are absent)."""
        first_exec: dict[int, int] = {}
        for t, c in zip(self.ticks, self.chunk_ids, strict=True):
            if c >= 0 and c not in first_exec:
                first_exec[c] = t
        return first_exec

    def reaction_tick(
        self, event_tick: int, first_exec: dict[int, int] | None = None
    ) -> int | None:
        """The tick of the first executed action informed by an observation taken after an
        event that became observable at `event_tick` (an event injected at tick e is applied
        before that tick's observation): the earliest first action over every chunk whose
        inference started at or after `event_tick`. None if no such chunk ran."""
        first_exec = self.first_executed_ticks() if first_exec is None else first_exec
        ticks = [
            first_exec[r.request_id]
            for r in self.inferences
            if r.start_tick >= event_tick and r.request_id in first_exec
        ]
        return min(ticks) if ticks else None

    def reaction_ticks(self) -> list[int]:
        """Per injected event e: ticks from e until the first executed action of a chunk whose
        observation was taken at or after e (the robot cannot react before that). Events the
        run ended before reacting to are left out."""
        first_exec = self.first_executed_ticks()
        out = []
        for e in self.events:
            t = self.reaction_tick(e, first_exec)
            if t is not None:
                out.append(t - e)
        return out

    def metrics(self) -> dict[str, Any]:
        done = [r for r in self.inferences if r.end_tick is not None]
        lat = [r.latency_s * 1e3 for r in done if r.latency_s is not None]
        comp = [r.compute_s * 1e3 for r in done if r.compute_s is not None]
        delays = [r.end_tick - r.start_tick for r in done if r.end_tick is not None]
        disc, within = self.boundary_discontinuity()
        react = self.reaction_ticks()
        jitter = self.jitter_ms()
        stalls = self.stall_ticks()
        rel = rollforward_relative_error(self.rollforward_checks)
        judged = [float(rel[j]) for j in self.rollforward_dims] if rel is not None else []
        return {
            "mode": self.mode,
            "ticks": len(self.ticks),
            "inferences": len(self.inferences),
            "compute_ms_mean": _mean(comp),
            "latency_ms_mean": _mean(lat) if self.real_time else None,
            "latency_ms_max": max(lat) if (lat and self.real_time) else None,
            "delay_ticks_mean": _mean(delays),
            "delay_ticks_max": max(delays) if delays else None,
            "stall_ticks": sum(stalls.values()),
            "stall_ticks_by_reason": stalls,
            "boundary_discontinuity": disc,
            "within_chunk_step": within,
            "jerk_rms": self.jerk_rms(),
            "jitter_p50_ms": None if jitter is None else jitter[0],
            "jitter_p99_ms": None if jitter is None else jitter[1],
            "reaction_ticks": react,
            "reaction_ms_mean": _mean([r * self.period_s * 1e3 for r in react]),
            "dropped_chunks": self.dropped_chunks,
            "failed_inferences": self.failed_inferences,
            "offset_out_of_range": sum(1 for r in self.inferences if r.offset_report),
            "overruns": self.overruns,
            "rollforward_checks": len(self.rollforward_checks),
            "rollforward_rel_error": None if rel is None else [float(v) for v in rel],
            "rollforward_rel_error_max": max(judged) if judged else None,
            "rollforward_warning": self.rollforward_warning,
            "corrector_ms_p50": _percentile_ms(self.corrector_s, 50),
            "corrector_ms_p99": _percentile_ms(self.corrector_s, 99),
            "corrections_rejected": self.corrections_rejected,
            "stopped": self.stopped,
        }


def _percentile_ms(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q) * 1e3) if xs else None


def _mean(xs) -> float | None:
    return float(np.mean(xs)) if len(xs) else None
