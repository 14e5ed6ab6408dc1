"""`vlash bench reaction`: the VLASH paper's reaction-speed table, measured instead of computed.

Reaction latency (paper, Sec. "Reaction Speed"): the time from an environment change to the
first executed action informed by an observation taken after it. The paper computes its
worst case from the inference latency L and the chunk's execution duration D = K / fps:
D + 2L for synchronous inference, 2L for asynchronous inference started back to back.

Here it is measured on a simulated robot under the wall clock at 50 Hz, with real
background inference (a thread or a process worker): a 2-joint reacher whose target jumps
(`vlash.sim.reacher`) receives many events at random instants, i.e. at random phases of
the chunk schedule (`TimedEvents` applies each one at the first observation taken after
its instant and stamps every observation and action). For each event the engine's
timeline says which chunk first executed after an observation taken after it
(`Timeline.reaction_tick`); its first action's send time minus the event's instant is the
reaction. Modes: Sync (K = 25, D = 500 ms, as the paper), Naive, VLASH, RTC and
training-time RTC (rtc_train, vlash_rtc_train: the pending actions as a clean prefix, no
guidance), the asynchronous ones back to back. Policies: the scripted tracking policy padded to the
paper's H100 latencies (`PaddedLatency`: 23.2 ms for Sync / VLASH / training-time RTC,
48.4 ms for RTC; every mode is run at both), and a real tiny model (the small VLA, random
weights, rendered camera, its own latency). The tiny model's inference stage per mode over
Sync's (`inference_ratio_vs_sync`) is what each method costs at inference: VLASH and
training-time RTC aim at <= 1.01 (`INFERENCE_RATIO_GOAL`), RTC pays for its VJP.

On a tick grid the formulas quantize: an inference whose observation is taken at a tick
lands at the first tick after capture + L, i.e. Δ = floor(L / P) + 1 ticks later (P the
control period), so the worst case is D + 2ΔP (Sync) and 2ΔP (async) for an event just
after a capture; both the paper's continuous formulas and these tick-aware ones are
reported (the tick-aware one also at the largest Δ a run saw: the tiny model's latency
varies, and VLASH's hand-over follows its delay estimate, the max over recent delays). Events during which the control loop itself stalled (a tick over two periods
late: the process descheduled on a loaded machine) are excluded and counted. Each
inference is also broken into stages (capture -> dispatch -> the policy's
own preprocess / inference / postprocess -> first executed action), p50 / p99.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vlash.cli_args import parse, usage_error
from vlash.core.action_space import ActionSpace
from vlash.report import machine, table, write_json
from vlash.runtime.interfaces import ChunkPolicy, Episodic
from vlash.runtime.modes import MODES, ModeName
from vlash.runtime.timeline import Timeline

PAPER_LATENCY_MS: dict[str, tuple[float, float]] = {
    "H100": (23.2, 48.4),
    "RTX 5090": (29.4, 49.6),
    "RTX 4090": (32.3, 54.2),
}
"""pi0.5 inference latency L in the paper's Table (Sync / VLASH, RTC), ms."""
WorkerKind = Literal["thread", "process"]
INFERENCE_RATIO_GOAL = 1.01
"""Methods that cost nothing at inference (VLASH, training-time RTC): tiny model inference
stage p50 at most this many times Sync's."""
ZERO_COST_MODES: tuple[ModeName, ...] = ("vlash", "rtc_train", "vlash_rtc_train")


# ---- formulas -------------------------------------------------------------------------


def delay_ticks(latency_s: float, period_s: float) -> int:
    """Δ: ticks from the tick an inference's observation is taken at to the tick its chunk
    lands at (the first tick after capture + L; an exact multiple of P lands one later,
    since the result comes after that tick's poll)."""
    return math.floor(latency_s / period_s + 1e-9) + 1


def formulas(mode: ModeName, latency_s: float, period_s: float, k: int) -> dict[str, float]:
    """Max and mean reaction (ms) for events uniform in time: continuous (the paper's
    D + 2L / 2L) and tick-aware (L replaced by ΔP; the sup, reached by an event just after
    a capture). Sync captures every D + L (ticks: K + Δ), async back to back every L (Δ)."""
    d = k * period_s
    big_d = delay_ticks(latency_s, period_s) * period_s
    if mode == "sync":
        cont_max, cont_mean = d + 2 * latency_s, (d + latency_s) / 2 + latency_s
        tick_max, tick_mean = d + 2 * big_d, (d + big_d) / 2 + big_d
    else:
        cont_max, cont_mean = 2 * latency_s, 1.5 * latency_s
        tick_max, tick_mean = 2 * big_d, 1.5 * big_d
    return {
        "formula_max_ms": cont_max * 1e3,
        "formula_mean_ms": cont_mean * 1e3,
        "formula_max_ms_ticks": tick_max * 1e3,
        "formula_mean_ms_ticks": tick_mean * 1e3,
        "formula_delay_ticks": delay_ticks(latency_s, period_s),
    }


def tick_max_ms(mode: ModeName, delay: int, period_s: float, k: int) -> float:
    """The tick-aware max reaction (ms) for a given Δ in ticks: (K + 2Δ)P for Sync, 2ΔP
    for async back to back."""
    return ((k if mode == "sync" else 0) + 2 * delay) * period_s * 1e3


def paper_table(fps: float = 50.0, k: int = 25) -> dict[str, dict[str, float]]:
    """The paper's reaction table recomputed from its own formulas and latencies."""
    out = {}
    for gpu, (lat, rtc_lat) in PAPER_LATENCY_MS.items():
        d = k / fps * 1e3
        sync, vlash, rtc = d + 2 * lat, 2 * lat, 2 * rtc_lat
        out[gpu] = {
            "latency_ms": lat,
            "rtc_latency_ms": rtc_lat,
            "sync_max_ms": sync,
            "rtc_max_ms": rtc,
            "vlash_max_ms": vlash,
            "speedup_vs_sync": sync / vlash,
            "speedup_vs_rtc": rtc / vlash,
        }
    return out


# ---- the robot side: events at given instants, every observation and action stamped ---


class TimedEvents:
    """Wraps an event-capable robot (`Eventful`): the wrapped robot's event is applied at
    the first observation taken at or after each instant of `event_times_s`, and every
    observation and action is stamped. Times are seconds since the first observation:
    wall time (perf_counter) under a real-time clock, tick x period under the simulated one.

    event_ticks[i]: the tick (observation index) at which event i became observable;
    action_times[t]: when the tick-t action was sent."""

    def __init__(
        self, robot: Any, event_times_s: Sequence[float], *, period_s: float, real_time: bool
    ):
        if not hasattr(robot, "inject_event"):
            raise TypeError("TimedEvents needs a robot with inject_event() (Eventful)")
        self.robot = robot
        self.event_times_s = sorted(float(t) for t in event_times_s)
        self.period_s = period_s
        self.real_time = real_time
        self._reset_stamps()

    def _reset_stamps(self) -> None:
        self.event_ticks: list[int] = []
        self.obs_times: list[float] = []
        self.action_times: list[float] = []
        self._origin: float | None = None

    @property
    def num_envs(self) -> int:
        return self.robot.num_envs

    @property
    def action_space(self) -> ActionSpace:
        return self.robot.action_space

    def reset(self, seed: int | None = None) -> None:
        self.robot.reset(seed)
        self._reset_stamps()

    def _now(self, tick: int) -> float:
        if not self.real_time:
            return tick * self.period_s
        now = time.perf_counter()
        if self._origin is None:
            self._origin = now
        return now - self._origin

    def get_observation(self) -> dict[str, Any]:
        tick = len(self.obs_times)
        now = self._now(tick)
        while (
            len(self.event_ticks) < len(self.event_times_s)
            and self.event_times_s[len(self.event_ticks)] <= now
        ):
            self.robot.inject_event()
            self.event_ticks.append(tick)
        self.obs_times.append(now)
        return self.robot.get_observation()

    def send_action(self, action: np.ndarray) -> None:
        self.action_times.append(self._now(len(self.action_times)))
        self.robot.send_action(action)

    def done(self) -> np.ndarray:
        if isinstance(self.robot, Episodic):
            return self.robot.done()
        return np.zeros(self.num_envs, dtype=bool)


def reactions_s(
    timeline: Timeline, robot: TimedEvents, stall_factor: float = 2.0
) -> list[tuple[float | None, bool]]:
    """Per scheduled event: (seconds from its instant to the first executed action informed
    by an observation taken after it, or None if the run ended first; whether the control
    loop itself stalled meanwhile: a tick interval over `stall_factor` periods between the
    tick it became observable and the reacting tick, i.e. a clock overrun such as the
    process being descheduled, which no inference mode causes)."""
    first = timeline.first_executed_ticks()
    gaps = np.diff(np.asarray(timeline.times_s), prepend=0.0) > stall_factor * timeline.period_s
    out: list[tuple[float | None, bool]] = [(None, False)] * len(robot.event_times_s)
    for i, (tau, seen) in enumerate(zip(robot.event_times_s, robot.event_ticks, strict=False)):
        tick = timeline.reaction_tick(seen, first)
        if tick is not None and tick < len(robot.action_times):
            out[i] = (robot.action_times[tick] - tau, bool(gaps[max(seen, 1) : tick + 1].any()))
    return out


def stage_stats(timeline: Timeline, after_s: float = 0.0) -> dict[str, dict[str, float]]:
    """p50 / p99 (ms) of each inference stage (`InferenceRecord.stage_seconds`) over the
    inferences started at or after `after_s` whose chunk executed; ``total`` is their sum
    (observation capture to first executed action)."""
    per: dict[str, list[float]] = {}
    for rec in timeline.inferences:
        if rec.status != "ok" or rec.start_s < after_s or rec.to_first_action_s is None:
            continue
        stages = rec.stage_seconds()
        for name, s in (stages | {"total": sum(stages.values())}).items():
            per.setdefault(name, []).append(s * 1e3)
    return {
        name: {
            "p50_ms": float(np.percentile(v, 50)),
            "p99_ms": float(np.percentile(v, 99)),
            "n": len(v),
        }
        for name, v in per.items()
    }


# ---- policies (picklable factories, for process workers) -------------------------------


@dataclass(frozen=True)
class ScriptedFactory:
    """The scripted tracking policy padded to at least `latency_s` per call."""

    latency_s: float
    horizon: int = 50
    num_joints: int = 2

    def __call__(self) -> ChunkPolicy:
        from vlash.policies.padded import PaddedLatency
        from vlash.sim.reacher import TrackingPolicy

        inner = TrackingPolicy(
            num_joints=self.num_joints, action_kind="absolute", chunk_size=self.horizon
        )
        return PaddedLatency(inner, self.latency_s)


@dataclass(frozen=True)
class SmallVLAFactory:
    """The small VLA (random weights: reaction depends on when, not what, it predicts),
    one camera, absolute actions; warmed up (plain, RTC and a clean prefix) before it is
    returned. It takes a prefix (max_prefix = H - 1: timing only, nothing is trained)."""

    horizon: int = 50
    image_size: int = 32
    seed: int = 0
    warm_rtc: bool = True
    """Also warm up RTC's guided sampling (its first autograd call takes seconds)."""

    def __call__(self) -> ChunkPolicy:
        import torch

        from vlash.core import features
        from vlash.core.normalize import Normalizer
        from vlash.policies import small_vla as sv
        from vlash.runtime.interfaces import RTCGuidance

        torch.manual_seed(self.seed)
        cfg = sv.SmallVLAConfig(
            horizon=self.horizon, image_size=self.image_size, max_prefix=self.horizon - 1
        )
        norm = Normalizer.identity({features.STATE: 2, features.ACTION: 2})
        policy = sv.SmallVLAPolicy(sv.SmallVLA(cfg), norm, ActionSpace.absolute(2), seed=self.seed)
        obs = {
            features.STATE: np.zeros((1, 2)),
            "observation.images.top": np.zeros((1, 64, 64, 3), np.uint8),
            features.TASK: ["reach the target"],
        }
        policy.infer(obs)
        policy.infer(
            obs, RTCGuidance(np.zeros((1, self.horizon, 2)), self.horizon, 2, 25, "prefix")
        )
        if self.warm_rtc:
            policy.infer(obs, RTCGuidance(np.zeros((1, self.horizon, 2)), self.horizon, 2, 25))
        return policy


def reacher_robot(seed: int) -> Any:
    from vlash.sim.reacher import JointReacher, ReacherConfig

    return JointReacher(1, ReacherConfig(num_joints=2, action_kind="absolute"), seed=seed)


def camera_robot(seed: int) -> Any:
    """reach_jump with a rendered 64 px camera (the capture stage renders it), no episode
    end and no random jumps of its own: only the injected events move the target."""
    from vlash.sim.tasks import make_task
    from vlash.sim.tasks.reach import ReachConfig

    cfg = ReachConfig(render=True, image_size=64, episode_steps=10**9)
    return make_task(
        "reach_jump", 1, action_kind="absolute", seed=seed, disturbance=0.0, config=cfg
    )


# ---- one measured run ------------------------------------------------------------------


@dataclass(frozen=True)
class BenchConfig:
    fps: float = 50.0
    execution_horizon: int = 25
    """K (Sync executes K actions per chunk: D = K / fps; RTC's s)."""
    horizon: int = 50
    seconds: float = 20.0
    """Per run."""
    events: int = 600
    """Per run, at uniformly random instants after the warm-up. They may fall closer
    together than a reaction: each is measured on its own (by which observation the
    executed chunk came from), so density only sharpens the max over phases."""
    warmup_s: float = 1.0
    latencies_ms: tuple[float, ...] = (23.2, 48.4)
    """Padded latencies; every mode runs at each. The headline table uses the first for
    Sync / Naive / VLASH and the last for RTC (the paper's H100 figures)."""
    modes: tuple[ModeName, ...] = MODES
    tiny_model: bool = True
    worker: WorkerKind = "thread"
    seed: int = 0

    @property
    def period_s(self) -> float:
        return 1.0 / self.fps


def event_times(cfg: BenchConfig, latency_s: float, rng: np.random.Generator) -> np.ndarray:
    """Uniform instants between the warm-up and the last moment a Sync reaction (with
    margin) still fits in the run."""
    tail = formulas("sync", latency_s, cfg.period_s, cfg.execution_horizon)
    end = cfg.seconds - tail["formula_max_ms_ticks"] / 1e3 - 0.3
    if end <= cfg.warmup_s:
        raise ValueError(f"seconds={cfg.seconds} is too short for a Sync reaction at this latency")
    return np.sort(rng.uniform(cfg.warmup_s, end, cfg.events))


def measure(
    cfg: BenchConfig,
    mode: ModeName,
    policy: str,
    latency_ms: float | None,
    factory: Any,
    robot: Any,
    *,
    thread_policy: ChunkPolicy | None = None,
    seed: int = 0,
) -> tuple[dict[str, Any], Timeline]:
    """One wall-clock run of `mode`; returns its row and its timeline."""
    from vlash.runtime.clock import WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.interfaces import Worker
    from vlash.runtime.workers import ProcessWorker, ThreadWorker

    rng = np.random.default_rng(seed)
    nominal_s = (latency_ms or 60.0) / 1e3
    timed = TimedEvents(
        robot, event_times(cfg, nominal_s, rng).tolist(), period_s=cfg.period_s, real_time=True
    )
    worker: Worker
    if cfg.worker == "process":
        num_threads = 1 if policy == "small_vla" else None
        worker = ProcessWorker(factory, num_threads=num_threads)
    else:
        worker = ThreadWorker(thread_policy if thread_policy is not None else factory())
    econf = EngineConfig(
        mode=mode,
        execution_horizon=cfg.execution_horizon,
        trigger="period" if mode == "sync" else "back_to_back",
        record_states=False,
    )
    tl = Engine(timed, worker, econf, WallClock(cfg.fps)).run(
        int(round(cfg.seconds * cfg.fps)), seed=seed
    )
    return summarize(cfg, mode, policy, latency_ms, tl, timed), tl


def summarize(
    cfg: BenchConfig,
    mode: ModeName,
    policy: str,
    latency_ms: float | None,
    tl: Timeline,
    timed: TimedEvents,
) -> dict[str, Any]:
    """The row of one run: measured reaction, the formulas at its latency, stages."""
    period = cfg.period_s
    measured = [(r, bad) for r, bad in reactions_s(tl, timed) if r is not None]
    react = [r for r, bad in measured if not bad]
    disturbed = [r for r, bad in measured if bad]
    done = [
        r
        for r in tl.inferences
        if r.status == "ok" and r.start_s >= cfg.warmup_s and r.compute_s is not None
    ]
    # capture -> result ready: what the formulas call L
    measured_l = [(r.capture_s or 0.0) + (r.dispatch_s or 0.0) + (r.compute_s or 0.0) for r in done]
    l_p50 = float(np.median(measured_l)) if measured_l else float("nan")
    basis = latency_ms / 1e3 if latency_ms is not None else l_p50
    f = formulas(mode, basis, period, cfg.execution_horizon)
    delays = Counter(r.delay_ticks for r in done)
    worst = max((d for d in delays if d is not None), default=int(f["formula_delay_ticks"]))
    m = tl.metrics()
    row: dict[str, Any] = {
        "mode": mode,
        "policy": policy,
        "latency_ms": latency_ms if latency_ms is not None else l_p50 * 1e3,
        "latency_source": "padded" if latency_ms is not None else "measured p50",
        "latency_ms_measured_p50": l_p50 * 1e3,
        "latency_ms_measured_max": max(measured_l) * 1e3 if measured_l else None,
        "delay_ticks": {str(k): v for k, v in sorted(delays.items()) if k is not None},
        "delay_estimate_ticks": {
            str(k): v for k, v in sorted(Counter(r.delay_estimate for r in done).items())
        },
        "events": len(react),
        "events_unreacted": len(timed.event_times_s) - len(measured),
        "events_disturbed": len(disturbed),
        "max_reaction_ms_disturbed": max(disturbed) * 1e3 if disturbed else None,
        "max_reaction_ms": max(react) * 1e3 if react else None,
        "mean_reaction_ms": float(np.mean(react)) * 1e3 if react else None,
        "p99_reaction_ms": float(np.percentile(react, 99)) * 1e3 if react else None,
        **f,
        "formula_max_ms_ticks_at_max_delay": tick_max_ms(
            mode, worst, period, cfg.execution_horizon
        ),
        "inferences": m["inferences"],
        "jitter_p99_ms": m["jitter_p99_ms"],
        "overruns": m["overruns"],
        "stall_ticks": m["stall_ticks"],
        "stages": stage_stats(tl, cfg.warmup_s),
    }
    if react:
        row["max_minus_formula_ms"] = row["max_reaction_ms"] - f["formula_max_ms"]
        row["max_minus_formula_ms_ticks"] = row["max_reaction_ms"] - f["formula_max_ms_ticks"]
        row["within_one_period"] = abs(row["max_minus_formula_ms"]) <= period * 1e3
        row["within_one_period_ticks"] = abs(row["max_minus_formula_ms_ticks"]) <= period * 1e3
    return row


# ---- the whole benchmark ---------------------------------------------------------------


def run(cfg: BenchConfig) -> dict[str, Any]:
    from tqdm import tqdm

    started = time.perf_counter()
    plan: list[tuple[ModeName, str, float | None]] = [
        (mode, "scripted", lat) for lat in cfg.latencies_ms for mode in cfg.modes
    ]
    if cfg.tiny_model:
        plan += [(mode, "small_vla", None) for mode in cfg.modes]
    vla_factory = SmallVLAFactory(cfg.horizon, seed=cfg.seed, warm_rtc="rtc" in cfg.modes)
    vla_policy: ChunkPolicy | None = None
    rows: list[dict[str, Any]] = []
    bar = tqdm(plan, desc="bench reaction", unit="run")
    for i, (mode, policy, lat) in enumerate(bar):
        bar.set_postfix_str(f"{mode} / {policy}" + (f" @ {lat:g} ms" if lat else ""))
        seed = cfg.seed + i
        if policy == "scripted":
            assert lat is not None
            factory: Any = ScriptedFactory(lat / 1e3, cfg.horizon)
            robot = reacher_robot(seed)
            thread_policy = None
        else:
            factory = vla_factory
            robot = camera_robot(seed)
            if cfg.worker == "thread" and vla_policy is None:
                import torch

                torch.set_num_threads(1)
                vla_policy = vla_factory()
            thread_policy = vla_policy
        row, _ = measure(
            cfg, mode, policy, lat, factory, robot, thread_policy=thread_policy, seed=seed
        )
        rows.append(row)
    bar.close()
    return assemble(cfg, rows, time.perf_counter() - started)


def assemble(cfg: BenchConfig, rows: list[dict[str, Any]], wall_s: float) -> dict[str, Any]:
    """The JSON payload: the headline table (paper's setting), per-latency tables, the tiny
    model's runs, stage breakdowns, target verdicts and the paper's own numbers."""
    period_ms = cfg.period_s * 1e3
    lat_main, lat_rtc = cfg.latencies_ms[0], cfg.latencies_ms[-1]
    scripted = [r for r in rows if r["policy"] == "scripted"]

    def pick(mode: str, lat: float) -> dict[str, Any] | None:
        return next((r for r in scripted if r["mode"] == mode and r["latency_ms"] == lat), None)

    keys = (
        "latency_ms",
        "max_reaction_ms",
        "mean_reaction_ms",
        "formula_max_ms",
        "formula_max_ms_ticks",
        "formula_mean_ms",
        "formula_mean_ms_ticks",
        "events",
        "within_one_period",
        "within_one_period_ticks",
    )
    modes: dict[str, dict[str, Any]] = {}
    for mode in cfg.modes:
        r = pick(mode, lat_rtc if mode == "rtc" else lat_main)
        if r is not None:
            modes[mode] = {k: r.get(k) for k in keys}

    def speedups(table_: dict[str, dict[str, Any]], key: str) -> dict[str, float]:
        sync = table_.get("sync", {}).get(key)
        return {
            m: sync / v[key]
            for m, v in table_.items()
            if sync is not None and v.get(key) and m != "sync"
        }

    sp = speedups(modes, "max_reaction_ms")
    targets: dict[str, Any] = {
        "within_one_period_of_formula": {m: v["within_one_period"] for m, v in modes.items()},
        "within_one_period_of_tick_formula": {
            m: v["within_one_period_ticks"] for m, v in modes.items()
        },
    }
    if "sync" in modes and "vlash" in modes:
        s, v = modes["sync"], modes["vlash"]

        def band(sync_ms: float, vlash_ms: float) -> tuple[float, float]:
            """The Sync / VLASH ratio if each max is off its formula by <= one period."""
            return (sync_ms - period_ms) / (vlash_ms + period_ms), (sync_ms + period_ms) / max(
                vlash_ms - period_ms, 1e-9
            )

        ratio = s["max_reaction_ms"] / v["max_reaction_ms"]
        cont = s["formula_max_ms"] / v["formula_max_ms"]
        ticks = s["formula_max_ms_ticks"] / v["formula_max_ms_ticks"]
        lo_c, hi_c = band(s["formula_max_ms"], v["formula_max_ms"])
        lo_t, hi_t = band(s["formula_max_ms_ticks"], v["formula_max_ms_ticks"])
        targets["vlash_over_sync"] = {
            "measured": ratio,
            "formula": cont,
            "formula_ticks": ticks,
            "formula_band_one_period": [lo_c, hi_c],
            "formula_ticks_band_one_period": [lo_t, hi_t],
            "matches_formula": lo_c <= ratio <= hi_c,
            "matches_tick_formula": lo_t <= ratio <= hi_t,
        }
    by_latency = {
        f"{lat:g}": {r["mode"]: r for r in scripted if r["latency_ms"] == lat}
        for lat in cfg.latencies_ms
    }
    tiny = {r["mode"]: r for r in rows if r["policy"] == "small_vla"}
    ratios = inference_ratios(tiny)
    if ratios:
        targets["inference_ratio_vs_sync_at_most_goal"] = {
            m: ratios[m] <= INFERENCE_RATIO_GOAL for m in ZERO_COST_MODES if m in ratios
        }
    stages = {f"{r['mode']}/{r['policy']}@{r['latency_ms']:.1f}ms": r["stages"] for r in rows}
    return {
        "benchmark": "reaction",
        "machine": machine() | {"loadavg": list(os.getloadavg())},
        "config": dataclasses.asdict(cfg),
        "fps": cfg.fps,
        "execution_duration_ms": cfg.execution_horizon * period_ms,
        "modes": modes,
        "speedup_max_vs_sync": sp,
        "formula_speedup_max_vs_sync": speedups(modes, "formula_max_ms"),
        "formula_speedup_max_vs_sync_ticks": speedups(modes, "formula_max_ms_ticks"),
        "targets": targets,
        "stages": stages,
        "by_latency": by_latency,
        "tiny_model": tiny,
        "inference_ratio_vs_sync": ratios,
        "inference_ratio_goal": INFERENCE_RATIO_GOAL,
        "paper": paper_table(cfg.fps, cfg.execution_horizon),
        "wall_s": wall_s,
    }


def inference_ratios(tiny: dict[str, dict[str, Any]]) -> dict[str, float]:
    """Per mode, the tiny model's inference stage p50 over Sync's (what the method costs at
    inference; {} without a Sync run or stages)."""

    def p50(row: dict[str, Any]) -> float | None:
        st = row.get("stages", {}).get("inference")
        return None if st is None else float(st["p50_ms"])

    sync = p50(tiny["sync"]) if "sync" in tiny else None
    if not sync:
        return {}
    return {m: v / sync for m, r in tiny.items() if m != "sync" and (v := p50(r)) is not None}


COLUMNS = [
    ("mode", "mode"),
    ("policy", "policy"),
    ("latency_ms", "L ms"),
    ("delay", "Δ ticks"),
    ("events", "events"),
    ("events_disturbed", "excluded"),
    ("max_reaction_ms", "max ms"),
    ("mean_reaction_ms", "mean ms"),
    ("formula_max_ms", "D+2L / 2L"),
    ("formula_max_ms_ticks", "tick formula"),
    ("formula_max_ms_ticks_at_max_delay", "at max Δ"),
    ("formula_mean_ms_ticks", "tick mean"),
    ("jitter_p99_ms", "jitter p99"),
    ("overruns", "overruns"),
]
STAGE_COLUMNS = [
    ("run", "run"),
    ("capture", "capture"),
    ("dispatch", "dispatch"),
    ("preprocess", "preprocess"),
    ("inference", "inference"),
    ("padding", "padding"),
    ("postprocess", "postprocess"),
    ("to_first_action", "to 1st action"),
    ("total", "total"),
]


def format_report(result: dict[str, Any]) -> str:
    rows = []
    for by_mode in list(result["by_latency"].values()) + [result["tiny_model"]]:
        for r in by_mode.values():
            rows.append(r | {"delay": ",".join(f"{k}x{v}" for k, v in r["delay_ticks"].items())})
    lines = [
        f"{result['fps']:g} Hz, Sync K={result['config']['execution_horizon']} "
        f"(D = {result['execution_duration_ms']:g} ms); async modes back to back",
        table(rows, COLUMNS, digits=1),
        "",
        "stages p50 / p99 ms (capture -> dispatch -> policy stages -> first executed action)",
    ]
    stage_rows = []
    for name, st in result["stages"].items():
        stage_rows.append(
            {"run": name}
            | {k: f"{v['p50_ms']:.2f}/{v['p99_ms']:.2f}" for k, v in st.items() if k != "n"}
        )
    lines.append(table(stage_rows, STAGE_COLUMNS))
    lines.append("")
    modes = result["modes"]
    for mode, v in modes.items():
        lines.append(
            f"{mode:>5} @ L={v['latency_ms']:g} ms: max {v['max_reaction_ms']:.1f} ms vs "
            f"D+2L/2L {v['formula_max_ms']:.1f} ({'within' if v['within_one_period'] else 'NOT within'}"
            f" one period), tick formula {v['formula_max_ms_ticks']:.1f} "
            f"({'within' if v['within_one_period_ticks'] else 'NOT within'} one period)"
        )
    ratios = result.get("inference_ratio_vs_sync") or {}
    if ratios:
        lines.append(
            "tiny model inference p50 / Sync's: "
            + ", ".join(f"{m} {v:.3f}x" for m, v in ratios.items())
            + f" (goal for {', '.join(ZERO_COST_MODES)}: <= {INFERENCE_RATIO_GOAL})"
        )
    t = result["targets"].get("vlash_over_sync")
    if t:
        lines.append(
            f"Sync / VLASH max reaction: measured {t['measured']:.2f}x; formula "
            f"{t['formula']:.2f}x ({'matches' if t['matches_formula'] else 'MISSED'} within one "
            f"period per max), tick formula {t['formula_ticks']:.2f}x "
            f"({'matches' if t['matches_tick_formula'] else 'MISSED'})"
        )
    p = result["paper"]["H100"]
    lines.append(
        f"paper (H100, from its formulas): Sync {p['sync_max_ms']:.1f} ms, VLASH "
        f"{p['vlash_max_ms']:.1f} ms, RTC {p['rtc_max_ms']:.1f} ms: {p['speedup_vs_sync']:.2f}x vs "
        f"Sync, {p['speedup_vs_rtc']:.2f}x vs RTC"
    )
    lines.append(f"wall time {result['wall_s']:.1f} s")
    return "\n".join(lines)


def plot(payload: dict[str, Any], path: str | Path) -> Path:
    """A PNG from the JSON alone: per mode of the headline table (`modes`), the measured max
    and mean reaction beside the tick formula's (D + 2ΔP / 2ΔP) and the paper's (D + 2L / 2L);
    one panel per mode, each on its own scale (Sync's is ten times the others')."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = payload["modes"]
    bars = (
        ("measured", "max_reaction_ms", "mean_reaction_ms", "tab:blue"),
        ("tick formula", "formula_max_ms_ticks", "formula_mean_ms_ticks", "0.55"),
        ("paper formula", "formula_max_ms", "formula_mean_ms", "0.82"),
    )
    fig, axes = plt.subplots(1, len(modes), figsize=(3.2 * len(modes), 3.6), squeeze=False)
    width = 0.26
    for ax, (mode, r) in zip(axes[0], modes.items(), strict=True):
        for i, (label, max_key, mean_key, color) in enumerate(bars):
            xs = np.arange(2) + (i - 1) * width
            ys = [r.get(max_key), r.get(mean_key)]
            for x, y in zip(xs, ys, strict=True):
                if y is None:
                    continue
                ax.bar(x, y, width, color=color, label=label if x == xs[0] else None)
                ax.annotate(
                    f"{y:.0f}", (x, y), ha="center", va="bottom", fontsize=7,
                    xytext=(0, 1), textcoords="offset points",
                )  # fmt: skip
        delay = payload.get("by_latency", {}).get(f"{r['latency_ms']:g}", {}).get(mode, {})
        delta = delay.get("formula_delay_ticks")
        ax.set_title(
            f"{mode}: L = {r['latency_ms']:g} ms" + (f", Δ = {delta}" if delta else ""),
            fontsize=10,
        )
        ax.set_xticks([0, 1], ["max", "mean"])
        ax.margins(y=0.12)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("reaction (ms)")
    axes[0][0].legend(fontsize=7, loc="upper right")
    fig.suptitle(
        f"Reaction to a target jump at {payload['fps']:g} Hz "
        f"(Sync D = {payload['execution_duration_ms']:g} ms): measured vs formulas",
        fontsize=11,
    )
    fig.tight_layout()
    from vlash.runtime.plot import save_figure

    return save_figure(fig, path)


PROG = "vlash bench reaction"


@dataclass(frozen=True)
class ReactionBenchConfig:
    """`vlash bench reaction`: the VLASH paper's reaction-speed table, measured instead of computed."""

    json: str | None = None  # write results here (and a PNG beside it)
    plot_only: str | None = None  # alone: redraw JSON's PNG (beside it), run nothing
    quick: bool = False  # 6 s and 200 events per run
    fps: float = 50.0  # control rate
    execution_horizon: int = 25  # K: Sync executes K actions per chunk (D = K / fps); RTC's s
    seconds: float | None = None  # per run (default 20)
    events: int | None = None  # per run (default 600)
    warmup_s: float = 1.0  # no events before this
    latencies_ms: tuple[float, ...] = (23.2, 48.4)  # padded latencies
    modes: tuple[ModeName, ...] = MODES  # modes to run
    no_tiny_model: bool = False  # skip the small VLA runs
    worker: WorkerKind = "thread"  # where background inference runs
    seed: int = 0  # events' and models' seed


def bench_config(args: ReactionBenchConfig) -> tuple[BenchConfig, str | None]:
    """The run's BenchConfig and the JSON path from the command line's options."""
    seconds = args.seconds or (6.0 if args.quick else 20.0)
    events = args.events or (200 if args.quick else 600)
    cfg = BenchConfig(
        fps=args.fps,
        execution_horizon=args.execution_horizon,
        seconds=seconds,
        events=events,
        warmup_s=args.warmup_s,
        latencies_ms=args.latencies_ms,
        modes=args.modes,
        tiny_model=not args.no_tiny_model,
        worker=args.worker,
        seed=args.seed,
    )
    return cfg, args.json


def main(argv: list[str] | None = None) -> int:
    args = parse(ReactionBenchConfig, argv, prog=PROG)
    if args.plot_only:  # --plot_only JSON: redraw JSON's PNG from it, run nothing
        if args != ReactionBenchConfig(plot_only=args.plot_only):
            raise usage_error(PROG, "--plot_only JSON takes no other option")
        path = Path(args.plot_only)
        print(plot(json.loads(path.read_text()), path.with_suffix(".png")))
        return 0
    cfg, json_path = bench_config(args)
    result = run(cfg)
    print(format_report(result))
    write_json(json_path, result)
    if json_path:
        print(f"wrote {plot(result, Path(json_path).with_suffix('.png'))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
