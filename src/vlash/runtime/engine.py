"""The control loop: one engine for every mode and both clocks.

Each tick, in this order:
  1. wait for the tick (SimClock: instant; WallClock: real time), inject scheduled events,
  2. read the observation and validate the robot state,
  3. take finished inferences from the worker, validate and place their chunks,
  4. start the next inference if the mode says so (conditioned as the mode says),
  5. execute the action the placed chunks assign to this tick (through the per-tick
     corrector when one is given: A2C2), or hold / stop if none.

A chunk is never executed past its end or past a planned hand-over; a tick without an
action is a stall, recorded with its reason.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Literal, get_args

import numpy as np

from vlash.core import features
from vlash.core.offsets import select_offset_steps
from vlash.core.quantize import dequantize, num_macro_actions, quantize
from vlash.core.rollforward import ActionRollForward, StateEstimator
from vlash.runtime.errors import (
    ChunkError,
    CorrectorError,
    InferenceError,
    InferenceTimeoutError,
    ObservationError,
    RuntimeFault,
)
from vlash.runtime.interfaces import (
    Clock,
    CorrectionInput,
    Corrector,
    Episodic,
    Eventful,
    InferenceRequest,
    InferenceResult,
    Robot,
    RTCGuidance,
    Worker,
)
from vlash.runtime.modes import (
    PREFIX_MODES,
    RTC_TIMING_MODES,
    Conditioning,
    ModeName,
    PlacedChunk,
    Schedule,
    SchedulerView,
    Trigger,
    make_mode,
)
from vlash.runtime.monitor import MonitorConfig, RollForwardMonitor
from vlash.runtime.timeline import InferenceRecord, StallReason, Timeline

log = logging.getLogger(__name__)

OnStarvation = Literal["hold", "stop"]
OnBadChunk = Literal["raise", "drop"]


@dataclass(frozen=True)
class EngineConfig:
    mode: ModeName = "vlash"
    execution_horizon: int = 4
    """K: actions executed from each chunk (in macro-actions when quantizing)."""
    trigger: Trigger = "period"
    """period: start an inference every K ticks; back_to_back: as soon as the last one lands."""
    quantization: float = 1.0
    """q >= 1: macro-actions per chunk = ceil(H / q). With rtc, rtc_train and vlash_rtc_train
    the pending macro-actions are handed to the policy back in its own action steps
    (`dequantize`: exact for integer q, interpolated for fractional q)."""
    on_starvation: OnStarvation = "hold"
    """hold: send the hold action when no chunk covers a tick; stop: end the run there."""
    on_bad_chunk: OnBadChunk = "raise"
    """raise: stop with ChunkError; drop: discard the chunk, count it, keep the old one."""
    trained_offsets: tuple[int, ...] | None = None
    """Offsets the policy was fine-tuned with (VLASH): the roll-forward uses the smallest one
    covering the delay estimate. None: roll forward exactly the delay estimate."""
    latency_window: int = 8
    """Wall clock: the delay estimate is taken over the delays (in ticks) of the last N inferences."""
    latency_percentile: float = 100.0
    """Wall clock: which percentile of that window is the estimate (100: the max)."""
    latency_warmup: int = 0
    """Wall clock: the first N measured delays are left out of the window (warm-up calls)."""
    initial_delay_steps: int = 1
    """Wall clock: the delay estimate before any inference has been measured."""
    inference_timeout_s: float = 30.0
    inference_retries: int = 0
    """A policy that raises is retried (a new inference on the next observation) up to N
    consecutive times, the robot holding meanwhile; then the run stops with InferenceError."""
    record_states: bool = True
    monitor: MonitorConfig = MonitorConfig()
    """The roll-forward monitor (`vlash.runtime.monitor`): each rolled-forward state is
    compared with the state the robot reports at the tick it was predicted for; a large
    error warns (strict: stops the run with RollForwardError)."""

    def __post_init__(self) -> None:
        checks = [
            ("mode", self.mode, get_args(ModeName)),
            ("trigger", self.trigger, get_args(Trigger)),
            ("on_starvation", self.on_starvation, get_args(OnStarvation)),
            ("on_bad_chunk", self.on_bad_chunk, get_args(OnBadChunk)),
        ]
        for name, value, valid in checks:
            if value not in valid:
                raise ValueError(f"unknown {name} {value!r}; valid: {list(valid)}")
        if self.latency_window < 1:
            raise ValueError("latency_window must be >= 1")
        if not 0.0 <= self.latency_percentile <= 100.0:
            raise ValueError(
                f"latency_percentile must be in [0, 100], got {self.latency_percentile}"
            )
        if self.latency_warmup < 0 or self.inference_retries < 0:
            raise ValueError("latency_warmup and inference_retries must be >= 0")


@dataclass
class _InFlight:
    request_id: int
    tick: int
    submitted_s: float
    handover_tick: int | None
    record: InferenceRecord
    captured_s: float = 0.0
    """perf_counter() when the observation it was started from was returned."""
    observation: dict | None = None
    """The observation handed to the policy (kept for a corrector only)."""


@dataclass
class _Run:
    """Mutable state of one `Engine.run`."""

    timeline: Timeline
    schedule: Schedule = field(default_factory=Schedule)
    in_flight: _InFlight | None = None
    last_start: int | None = None
    last_action: np.ndarray | None = None
    measured: deque[int] = field(default_factory=deque)
    next_id: int = 0
    executed_any: bool = False
    captured_s: float = 0.0
    """perf_counter() when this tick's observation was returned."""
    awaiting_first: dict[int, tuple[InferenceRecord, float]] = field(default_factory=dict)
    """Wall clock: landed chunk id -> (its record, perf_counter() when its call returned),
    until its first action is sent."""
    landed: int = 0
    """Inferences landed so far (the first `latency_warmup` are not measured)."""
    failures: int = 0
    """Consecutive inferences that raised (reset by a successful one)."""
    monitor: RollForwardMonitor | None = None
    chunk_observations: dict[int, dict] = field(default_factory=dict)
    """With a corrector: placed chunk id -> the observation it was planned from."""


class Engine:
    """Drives `robot` with chunks from `worker` under `clock`, in the configured mode."""

    def __init__(
        self,
        robot: Robot,
        worker: Worker,
        config: EngineConfig,
        clock: Clock,
        estimator: StateEstimator | None = None,
        *,
        owns_worker: bool = True,
        corrector: Corrector | None = None,
    ):
        """owns_worker: `run` closes the worker when it ends. False: the caller reuses the
        worker across runs (and closes it); `run` then waits for its in-flight inference so
        the next run starts on an idle worker. corrector: runs every tick a chunk covers and
        replaces the base action (A2C2, `vlash.policies.a2c2`); its time is recorded per tick
        (`Timeline.corrector_s`)."""
        self.robot = robot
        self.worker = worker
        self.owns_worker = owns_worker
        self.timeline: Timeline | None = None
        """The timeline of the current (or last) run, also when `run` raised."""
        self.config = config
        self.clock = clock
        spec = worker.spec
        space = spec.action_space
        if space.action_dim != robot.action_space.action_dim:
            raise ValueError(
                f"policy action dim {space.action_dim} != robot action dim {robot.action_space.action_dim}"
            )
        if space.state_dim != robot.action_space.state_dim:
            raise ValueError(
                f"policy state dim {space.state_dim} != robot state dim {robot.action_space.state_dim}"
            )
        if config.mode == "rtc" and not spec.supports_rtc:
            raise ValueError("mode 'rtc' needs a policy with supports_rtc=True (guided sampling)")
        if config.mode in PREFIX_MODES and not spec.supports_prefix:
            raise ValueError(
                f"mode {config.mode!r} hands the policy the pending actions as a clean prefix: "
                "it needs a policy with supports_prefix=True, i.e. one trained with training-time "
                "RTC (vlash train --rtc_train.max_delay=N); this policy was not"
            )
        self.sim_delay = worker.simulated_delay_steps
        """Δ in ticks when the worker fixes it (simulated clock); None: measured."""
        by_tick = bool(getattr(worker, "releases_by_tick", self.sim_delay is not None))
        """The worker releases results at simulated ticks (fixed or drawn delays)."""
        if by_tick == clock.real_time:
            raise ValueError(
                "a worker with a fixed simulated delay goes with a simulated clock (SimClock); "
                "a real-time worker (thread, process, remote) with a real-time clock (WallClock)"
            )
        self.space = space
        self.policy_horizon = spec.horizon
        self.horizon = num_macro_actions(spec.horizon, config.quantization)
        self.mode = make_mode(
            config.mode,
            horizon=self.horizon,
            execution_horizon=config.execution_horizon,
            trigger=config.trigger,
        )
        if (
            self.sim_delay is not None
            and config.mode in RTC_TIMING_MODES
            and config.execution_horizon + self.sim_delay > self.horizon
        ):
            raise ValueError(
                f"mode {config.mode} executes chunk indices Δ..Δ+K-1: needs K + Δ <= H, got "
                f"K={config.execution_horizon}, Δ={self.sim_delay}, H={self.horizon}"
            )
        self.estimator = estimator or ActionRollForward(space)
        if corrector is not None and config.quantization != 1.0:
            raise ValueError(
                "a per-tick corrector corrects the policy's own actions: it cannot run with "
                f"quantization {config.quantization} (macro-actions); use quantization 1"
            )
        self.corrector = corrector

    # ---------------------------------------------------------------------------------
    def _delay_estimate(self, measured: deque[int]) -> tuple[int, int | None, str | None]:
        """(Δ to plan with, the trained offset chosen for it (VLASH with trained offsets,
        else None), a report when Δ exceeds the trained offsets, else None)."""
        cfg = self.config
        if self.sim_delay is not None:
            delay = self.sim_delay
        elif measured:
            delay = int(np.percentile(list(measured), cfg.latency_percentile, method="higher"))
        else:
            delay = cfg.initial_delay_steps
        if cfg.mode == "vlash" and cfg.trained_offsets is not None:
            choice = select_offset_steps(delay, cfg.trained_offsets)
            return choice.offset, choice.offset, (None if choice.in_range else choice.report())
        return delay, None, None

    def _validate_state(self, obs: dict, tick: int) -> np.ndarray:
        if features.STATE not in obs:
            raise ObservationError(
                f"observation at tick {tick} has no {features.STATE!r}; keys: {sorted(obs)}"
            )
        state = np.asarray(obs[features.STATE], dtype=np.float64)
        want = (self.robot.num_envs, self.space.state_dim)
        if state.shape != want:
            raise ObservationError(
                f"robot state at tick {tick} has shape {state.shape}, expected {want}"
            )
        if not np.isfinite(state).all():
            raise ObservationError(f"robot state at tick {tick} contains NaN/inf")
        return state

    def _validate_chunk(self, res: InferenceResult) -> np.ndarray:
        if res.error is not None:
            raise InferenceError(f"policy raised during inference {res.request_id}:\n{res.error}")
        chunk = res.chunk
        want = (self.robot.num_envs, self.policy_horizon, self.space.action_dim)
        if chunk is None or chunk.shape != want:
            raise ChunkError(
                f"inference {res.request_id} returned a chunk of shape "
                f"{None if chunk is None else chunk.shape}, expected [B, H, A] = {list(want)}"
            )
        if not np.isfinite(chunk).all():
            raise ChunkError(f"inference {res.request_id} returned a chunk with NaN/inf")
        try:
            return quantize(chunk, self.config.quantization, self.space)
        except ValueError as e:  # a macro-action beyond the action bounds
            raise ChunkError(f"inference {res.request_id}: {e}") from e

    def prepare_request(
        self, view: SchedulerView, state: np.ndarray, obs: dict
    ) -> tuple[Conditioning, dict]:
        """The mode's conditioning and the observation handed to the policy (the state
        replaced by the one the mode chose, the measured one kept beside it when they differ).
        This is all VLASH adds to an inference call."""
        cond = self.mode.condition(view, state, self.estimator, obs)
        if cond.rtc is not None and self.config.quantization != 1.0:
            cond = replace(cond, rtc=self._guidance_in_policy_steps(cond.rtc))
        policy_obs = dict(obs)
        policy_obs[features.STATE] = cond.state.astype(np.float32)
        if cond.pending > 0:
            policy_obs[features.OBSERVED_STATE] = state.astype(np.float32)
        return cond, policy_obs

    def _guidance_in_policy_steps(self, g: RTCGuidance) -> RTCGuidance:
        """The mode aligns the previous chunk in ticks, i.e. macro-actions; RTC's frozen
        prefix (and training-time RTC's clean prefix) live in the policy's own action steps:
        macro-action i spans policy time (i q, (i+1) q], so d pending macro-actions are the
        first floor(d q) policy steps and K executed ones floor(K q)."""
        q, h = self.config.quantization, self.policy_horizon
        steps = dequantize(np.asarray(g.prev_actions)[:, : g.num_valid], q, self.space, h)
        prev = np.zeros(steps.shape[:1] + (h,) + steps.shape[2:], dtype=np.float64)
        prev[:, : steps.shape[1]] = steps
        n = steps.shape[1]
        return replace(
            g,
            prev_actions=prev,
            num_valid=n,
            delay=min(math.floor(g.delay * q + 1e-9), n),
            execution_horizon=min(math.floor(g.execution_horizon * q + 1e-9), h),
        )

    # ---------------------------------------------------------------------------------
    def run(
        self, max_ticks: int, *, events: Iterable[int] = (), seed: int | None = None
    ) -> Timeline:
        """Run up to `max_ticks` ticks (fewer if every env is done or the run stops).
        The worker is closed when this returns or raises."""
        cfg = self.config
        pending_events = sorted(set(int(e) for e in events))
        eventful = self.robot if isinstance(self.robot, Eventful) else None
        if pending_events and eventful is None:
            raise ValueError("events were requested but the robot has no inject_event()")
        run = _Run(
            timeline=Timeline(
                mode=cfg.mode,
                period_s=self.clock.period_s,
                real_time=self.clock.real_time,
                execution_horizon=cfg.execution_horizon,
                horizon=self.horizon,
            ),
            measured=deque(maxlen=cfg.latency_window),
        )
        self.timeline = run.timeline
        run.monitor = RollForwardMonitor(cfg.monitor, self.space, run.timeline)
        episodic = self.robot if isinstance(self.robot, Episodic) else None
        self.robot.reset(seed=seed)
        self.clock.start()
        try:
            for tick in range(max_ticks):
                t_now = self.clock.wait_tick(tick)
                if eventful is not None and pending_events and tick == pending_events[0]:
                    eventful.inject_event()
                    run.timeline.events.append(pending_events.pop(0))
                t_obs = time.perf_counter()
                obs = self.robot.get_observation()
                run.captured_s = time.perf_counter()
                run.timeline.capture_s.append(run.captured_s - t_obs)
                state = self._validate_state(obs, tick)
                if run.monitor.due(tick):  # robot.done() only when a check is due
                    active = None if episodic is None else ~np.asarray(episodic.done())
                    run.monitor.observe(tick, state, active)
                self._land(run, tick)
                self._check_timeout(run)
                self._maybe_start(run, tick, t_now, state, obs)
                if not self._act(run, tick, t_now, state, obs):
                    break
                if isinstance(self.robot, Episodic) and np.all(self.robot.done()):
                    break
        finally:
            self.clock.stop()
            if self.owns_worker:
                self.worker.close()
            else:
                self._drain(run)
        run.timeline.overruns = self.clock.overruns
        return run.timeline

    def _drain(self, run: _Run) -> None:
        """Wait (up to the inference timeout) for the inference still in flight, so a reused
        worker starts the next run idle; its result is discarded."""
        if run.in_flight is None:
            return
        deadline = time.perf_counter() + self.config.inference_timeout_s
        try:
            while time.perf_counter() < deadline:
                if any(r.request_id == run.in_flight.request_id for r in self.worker.poll(2**62)):
                    return
                time.sleep(0.001)
        except RuntimeFault:
            return  # a dead worker has nothing left in flight
        log.warning("inference %d still running when the run ended", run.in_flight.request_id)

    def _land(self, run: _Run, tick: int) -> None:
        """Validate and place every finished inference."""
        for res in self.worker.poll(tick):
            flight = run.in_flight
            if flight is None or res.request_id != flight.request_id:
                continue  # a stale result (e.g. after a drop) is never executed
            rec = flight.record
            rec.end_tick = tick
            rec.compute_s = res.compute_s
            rec.latency_s = time.perf_counter() - flight.submitted_s
            rec.stages = dict(res.stages)
            rec.dispatch_s = max(0.0, res.started_s - flight.captured_s)
            run.landed += 1
            if run.landed > self.config.latency_warmup:
                run.measured.append(tick - flight.tick)
            run.in_flight = None
            if res.error is not None and run.failures < self.config.inference_retries:
                run.failures += 1
                rec.status = "failed"
                run.timeline.failed_inferences += 1
                run.last_start = None  # retry at once, on the next observation
                log.warning(
                    "inference %d failed (retry %d of %d):\n%s",
                    res.request_id,
                    run.failures,
                    self.config.inference_retries,
                    res.error,
                )
                continue
            if res.error is None:
                run.failures = 0
            try:
                chunk = self._validate_chunk(res)
            except ChunkError:
                if self.config.on_bad_chunk == "raise":
                    raise
                rec.status = "dropped"
                run.timeline.dropped_chunks += 1
                continue
            start, end = self.mode.place(flight.tick, tick, flight.handover_tick)
            run.schedule.place(PlacedChunk(flight.request_id, chunk, start, end), tick)
            if flight.observation is not None:
                live = {c.chunk_id for c in run.schedule.chunks}
                run.chunk_observations = {
                    k: v for k, v in run.chunk_observations.items() if k in live
                }
                run.chunk_observations[flight.request_id] = flight.observation
            rec.status = "ok"
            if self.clock.real_time:
                run.awaiting_first[flight.request_id] = (rec, res.finished_s)

    def _check_timeout(self, run: _Run) -> None:
        if run.in_flight is None or not self.clock.real_time:
            return
        waited = time.perf_counter() - run.in_flight.submitted_s
        if waited > self.config.inference_timeout_s:
            raise InferenceTimeoutError(
                f"inference {run.in_flight.request_id} still running after {waited:.1f} s "
                f"(timeout {self.config.inference_timeout_s} s)"
            )

    def _maybe_start(
        self, run: _Run, tick: int, t_now: float, state: np.ndarray, obs: dict
    ) -> None:
        """Start the next inference if the mode says so."""
        delay, offset, offset_report = self._delay_estimate(run.measured)
        view = SchedulerView(
            tick=tick,
            schedule=run.schedule,
            in_flight=run.in_flight is not None,
            last_start_tick=run.last_start,
            delay_estimate=delay,
        )
        if not self.mode.should_start(view):
            return
        cond, policy_obs = self.prepare_request(view, state, obs)
        if cond.handover_tick is not None:
            run.schedule.truncate(cond.handover_tick)
        keep = self.config.record_states
        rec = InferenceRecord(
            request_id=run.next_id,
            start_tick=tick,
            start_s=t_now,
            conditioned_state=cond.state.copy() if keep else None,
            observed_state=state.copy() if keep else None,
            pending=cond.pending,
            delay_estimate=delay,
            offset_report=offset_report,
            offset=offset,
        )
        if offset_report and not any(r.offset_report for r in run.timeline.inferences):
            log.warning("inference %d: %s", run.next_id, offset_report)
        previous = run.timeline.inferences[-1].offset if run.timeline.inferences else None
        if offset is not None and offset != previous:
            log.info(
                "inference %d: trained offset %d chosen for the delay estimate", run.next_id, offset
            )
        run.timeline.inferences.append(rec)
        if run.monitor is not None:
            run.monitor.expect(run.next_id, tick, cond.pending, cond.state, state)
        rec.capture_s = run.timeline.capture_s[-1] if run.timeline.capture_s else None
        run.in_flight = _InFlight(
            run.next_id,
            tick,
            time.perf_counter(),
            cond.handover_tick,
            rec,
            run.captured_s,
            policy_obs if self.corrector is not None else None,
        )
        self.worker.submit(InferenceRequest(run.next_id, tick, policy_obs, cond.rtc))
        run.next_id += 1
        run.last_start = tick
        self._land(run, tick)  # Δ = 0 lands in the same tick

    def _correct(self, run: _Run, chunk: PlacedChunk, index: int, obs: dict) -> np.ndarray:
        """The corrector's action for this tick, timed; a non-finite row executes the base
        action (counted), a wrong shape or an exception stops the run (CorrectorError)."""
        assert self.corrector is not None
        base = chunk.actions[:, index]
        inp = CorrectionInput(obs, chunk.actions, index, run.chunk_observations[chunk.chunk_id])
        t0 = time.perf_counter()
        try:
            out = self.corrector.correct(inp)
        except Exception as e:
            raise CorrectorError(f"the corrector raised at chunk index {index}: {e!r}") from e
        run.timeline.corrector_s.append(time.perf_counter() - t0)
        out = np.asarray(out, dtype=np.float64)
        if out.shape != base.shape:
            raise CorrectorError(
                f"the corrector returned an action of shape {out.shape}, expected {base.shape}"
            )
        bad = ~np.isfinite(out).all(axis=-1)
        if bad.any():
            run.timeline.corrections_rejected += int(bad.sum())
            out = np.where(bad[:, None], base, out)
        return out

    def _act(self, run: _Run, tick: int, t_now: float, state: np.ndarray, obs: dict) -> bool:
        """Execute this tick's action or stall; False when the run must stop."""
        tl = run.timeline
        hit = run.schedule.action_at(tick)
        if hit is not None:
            chunk, index = hit
            if self.corrector is None:
                action = chunk.actions[:, index]
            else:
                action = self._correct(run, chunk, index, obs)
            run.executed_any = True
            landed = run.awaiting_first.pop(chunk.chunk_id, None)
            if landed is not None:
                landed[0].to_first_action_s = time.perf_counter() - landed[1]
            tl.record_tick(tick, t_now, chunk.chunk_id, index, "", action, state)
        else:
            reason: StallReason
            if not run.executed_any:
                reason = "warmup"
            elif self.mode.stall_is_by_design() and run.in_flight is not None:
                reason = "sync_wait"
            else:
                reason = "starved"
            if reason == "starved" and self.config.on_starvation == "stop":
                tl.stopped = f"starved at tick {tick}: no chunk covered it"
                tl.record_tick(tick, t_now, -1, -1, reason, None, state)
                return False
            action = self.space.hold_action(state, run.last_action)
            tl.record_tick(tick, t_now, -1, -1, reason, action, state)
        self.robot.send_action(action)
        run.last_action = action
        return True
