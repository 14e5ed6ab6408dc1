"""`vlash bench engine`: what the runtime costs.

1. vlash_overhead_ratio: time of a VLASH inference call (mode conditioning with the
   roll-forward over the pending actions + the policy call) over a Sync call (conditioning
   on the current state + the same policy call), interleaved in one run. Target <= 1.01.
2. jitter_p99_ms: control-period jitter at 50 Hz while a ~20 ms CPU policy infers back to
   back on a thread worker and on a process worker. Target (process) <= 2.0 ms.
"""

from __future__ import annotations

import dataclasses
import functools
import statistics
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlash.cli_args import parse
from vlash.core import features
from vlash.core.action_space import ActionSpace
from vlash.report import machine, table, write_json


@dataclass(frozen=True)
class MatmulPolicy:
    """A compute-bound stand-in for a VLA forward pass: `layers` dense layers over `tokens`
    tokens of width `width`, then a linear head to an [H, A] chunk. Picklable factory."""

    layers: int = 4
    tokens: int = 256
    width: int = 512
    chunk_size: int = 50
    dim: int = 6

    @property
    def horizon(self) -> int:
        return self.chunk_size

    @property
    def action_space(self) -> ActionSpace:
        return ActionSpace.delta(self.dim)

    @property
    def supports_rtc(self) -> bool:
        return False

    def __call__(self) -> MatmulPolicy:
        return self

    def describe(self) -> dict[str, int]:
        """The shape that makes it what it is, for the results file (its fields only: the
        cached weights are not a description)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @functools.cached_property
    def _weights(self) -> tuple[list[Any], Any]:
        """Built on first use (in the process that runs the policy), then cached."""
        import torch

        g = torch.Generator().manual_seed(0)
        w = [
            torch.randn(self.width, self.width, generator=g) / self.width**0.5
            for _ in range(self.layers)
        ]
        head = torch.randn(self.width, self.chunk_size * self.dim, generator=g) * 1e-3
        return w, head

    def infer(self, observation, rtc=None) -> np.ndarray:
        import torch

        w, head = self._weights
        state = torch.as_tensor(np.asarray(observation[features.STATE]), dtype=torch.float32)
        b = state.shape[0]
        with torch.inference_mode():
            x = torch.ones(b, self.tokens, self.width) * state.mean()
            for layer in w:
                x = torch.tanh(x @ layer)
            out = x.mean(dim=1) @ head
        return out.reshape(b, self.chunk_size, self.dim).double().numpy()


def median_call_ms(policy: MatmulPolicy, n: int = 7) -> float:
    obs = {features.STATE: np.zeros((1, policy.dim))}
    policy.infer(obs)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        policy.infer(obs)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def calibrate(target_ms: float, *, tokens: int = 256, width: int = 512) -> MatmulPolicy:
    """Pick the layer count that makes one call take ~target_ms on this CPU (1 thread):
    estimate from a 2-layer probe, then correct once from the real model's timing."""
    per_layer = median_call_ms(MatmulPolicy(layers=2, tokens=tokens, width=width)) / 2
    layers = max(1, round(target_ms / per_layer))
    actual = median_call_ms(MatmulPolicy(layers=layers, tokens=tokens, width=width))
    layers = max(1, round(layers * target_ms / actual))
    return MatmulPolicy(layers=layers, tokens=tokens, width=width)


def measure_overhead(policy: MatmulPolicy, repeats: int, pending: int = 4) -> dict:
    """Interleave Sync and VLASH inference calls through the engine's own request path."""
    from vlash.runtime.clock import SimClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.modes import PlacedChunk, Schedule, SchedulerView
    from vlash.runtime.workers import SimulatedDelayWorker
    from vlash.sim.reacher import JointReacher, ReacherConfig

    rng = np.random.default_rng(0)
    state = rng.normal(size=(1, policy.dim))
    obs = {features.STATE: state, "observation.images.top": np.zeros((1, 224, 224, 3), np.uint8)}
    engines = {
        m: Engine(
            JointReacher(1, ReacherConfig(num_joints=policy.dim, action_kind="delta")),
            SimulatedDelayWorker(policy, pending),
            EngineConfig(mode=m, execution_horizon=10),
            SimClock(),
        )
        for m in ("sync", "vlash")
    }
    schedule = Schedule()
    schedule.place(
        PlacedChunk(0, rng.normal(size=(1, policy.chunk_size, policy.dim)), 0, policy.chunk_size), 0
    )
    view = SchedulerView(
        tick=10, schedule=schedule, in_flight=False, last_start_tick=0, delay_estimate=pending
    )

    def call(engine) -> tuple[float, float]:
        t0 = time.perf_counter()
        cond, policy_obs = engine.prepare_request(view, state, obs)
        t1 = time.perf_counter()
        policy.infer(policy_obs, cond.rtc)
        return time.perf_counter() - t0, t1 - t0

    for e in engines.values():  # warm-up
        call(e)
    total: dict[str, list[float]] = {"sync": [], "vlash": []}
    prep: dict[str, list[float]] = {"sync": [], "vlash": []}
    for i in range(repeats):
        order = ("sync", "vlash") if i % 2 == 0 else ("vlash", "sync")
        for m in order:
            t, p = call(engines[m])
            total[m].append(t)
            prep[m].append(p)
    assert engines["vlash"].prepare_request(view, state, obs)[0].pending == pending
    med = {m: statistics.median(v) for m, v in total.items()}
    # Each VLASH call is compared with the Sync call made right next to it, so load that
    # drifts over the run (this machine is shared) cancels out of the ratio.
    paired = statistics.median(v / s for v, s in zip(total["vlash"], total["sync"], strict=True))
    return {
        "sync_call_ms": med["sync"] * 1e3,
        "vlash_call_ms": med["vlash"] * 1e3,
        "vlash_overhead_ratio": paired,
        "ratio_of_medians": med["vlash"] / med["sync"],
        "sync_prepare_us": statistics.median(prep["sync"]) * 1e6,
        "vlash_prepare_us": statistics.median(prep["vlash"]) * 1e6,
        "repeats": repeats,
    }


def core_split() -> tuple[set[int] | None, set[int] | None]:
    """(control-loop cores, inference cores): the last core for inference, the rest for
    control; None, None when there is one core or affinity is unsupported."""
    import os

    if not hasattr(os, "sched_getaffinity"):
        return None, None
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        return None, None
    return set(cores[:-1]), {cores[-1]}


def measure_jitter(
    policy: MatmulPolicy, worker_kind: str, seconds: float, fps: float, pin: bool, realtime: bool
) -> dict:
    import os

    from vlash.runtime.clock import WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.interfaces import Worker
    from vlash.runtime.workers import ProcessWorker, ThreadWorker, pin_current_thread
    from vlash.sim.reacher import JointReacher, ReacherConfig

    control, inference = core_split() if pin else (None, None)
    before = os.sched_getaffinity(0) if control else None
    pin_current_thread(control)
    try:
        robot = JointReacher(1, ReacherConfig(num_joints=policy.dim, action_kind="delta"))
        worker: Worker
        if worker_kind == "process":
            worker = ProcessWorker(policy, num_threads=1, cpus=inference)
        else:
            worker = ThreadWorker(policy, cpus=inference)
        cfg = EngineConfig(
            mode="vlash", execution_horizon=10, trigger="back_to_back", record_states=False
        )
        clock = WallClock(fps, realtime=realtime)
        tl = Engine(robot, worker, cfg, clock).run(int(seconds * fps))
    finally:
        pin_current_thread(before)
    m = tl.metrics()
    return {
        "worker": worker_kind,
        "setup": ("pinned" if control else "unpinned")
        + (" + SCHED_FIFO" if clock.realtime_used else ""),
        "realtime": clock.realtime_used,
        "pinned": (
            {"control": sorted(control), "inference": sorted(inference)}
            if control and inference
            else None
        ),
        "ticks": m["ticks"],
        "inferences": m["inferences"],
        "compute_ms_mean": m["compute_ms_mean"],
        "jitter_p50_ms": m["jitter_p50_ms"],
        "jitter_p99_ms": m["jitter_p99_ms"],
        "overruns": m["overruns"],
        "stall_ticks": m["stall_ticks"],
    }


@dataclass(frozen=True)
class EngineBenchConfig:
    """`vlash bench engine`: VLASH's per-call overhead over Sync and control-loop jitter."""

    json: str | None = None  # write results here
    fps: float = 50.0  # control rate of the jitter runs
    inference_ms: float = 20.0  # target duration of one policy call
    seconds: float = 10.0  # per worker, for jitter
    repeats: int = 200  # interleaved calls per mode
    quick: bool = False  # 3 s per worker, 30 repeats
    no_pin: bool = False  # tuned runs: do not pin control and inference apart
    no_realtime: bool = False  # tuned runs: do not ask for SCHED_FIFO


def main(argv: list[str] | None = None) -> int:
    args = parse(EngineBenchConfig, argv, prog="vlash bench engine")
    if args.quick:
        args = dataclasses.replace(args, seconds=3.0, repeats=30)

    import torch
    from tqdm import tqdm

    torch.set_num_threads(1)
    policy = calibrate(args.inference_ms)
    steps = tqdm(total=5, desc="bench engine", unit="part")
    overhead = measure_overhead(policy, args.repeats)
    steps.update()
    runs = []
    for kind in ("thread", "process"):
        for tuned in (False, True):
            pin = tuned and not args.no_pin
            rt = tuned and not args.no_realtime
            runs.append(measure_jitter(policy, kind, args.seconds, args.fps, pin=pin, realtime=rt))
            runs[-1]["tuned"] = tuned
            steps.update()
    steps.close()

    print(
        f"\npolicy: {policy.layers} layers x {policy.tokens} tokens x {policy.width} wide (target {args.inference_ms:g} ms, 1 thread)"
    )
    print(
        table(
            [
                {
                    "mode": "sync",
                    "call_ms": overhead["sync_call_ms"],
                    "prep_us": overhead["sync_prepare_us"],
                },
                {
                    "mode": "vlash",
                    "call_ms": overhead["vlash_call_ms"],
                    "prep_us": overhead["vlash_prepare_us"],
                },
            ],
            [
                ("mode", "mode"),
                ("call_ms", "inference call ms (median)"),
                ("prep_us", "conditioning µs"),
            ],
        )
    )
    ratio = overhead["vlash_overhead_ratio"]
    print(
        f"vlash_overhead_ratio = {ratio:.4f}  (target <= 1.01: {'met' if ratio <= 1.01 else 'MISSED'})\n"
    )
    print(
        table(
            runs,
            [
                ("worker", "worker"),
                ("setup", "control loop"),
                ("compute_ms_mean", "inference ms"),
                ("inferences", "inferences"),
                ("jitter_p50_ms", "jitter p50 ms"),
                ("jitter_p99_ms", "jitter p99 ms"),
                ("overruns", "overruns"),
            ],
        )
    )
    tuned_runs = {r["worker"]: r for r in runs if r["tuned"]}
    default = {r["worker"]: r for r in runs if not r["tuned"]}
    p99 = tuned_runs["process"]["jitter_p99_ms"]
    print(
        f"jitter_p99_ms (process, {tuned_runs['process']['setup']}) = {p99:.3f}  "
        f"(target <= 2.0: {'met' if p99 <= 2.0 else 'MISSED'}); "
        f"default set-up: {default['process']['jitter_p99_ms']:.3f}"
    )
    payload = {
        "benchmark": "engine",
        "machine": machine(),
        "fps": args.fps,
        "policy": policy.describe() | {"target_ms": args.inference_ms, "threads": 1},
        "vlash_overhead_ratio": ratio,
        "overhead": overhead,
        "jitter_p99_ms": {k: v["jitter_p99_ms"] for k, v in tuned_runs.items()},
        "jitter_p99_ms_default_setup": {k: v["jitter_p99_ms"] for k, v in default.items()},
        "jitter_runs": runs,
        "targets": {"vlash_overhead_ratio": 1.01, "jitter_p99_ms_process": 2.0},
        "met": {"vlash_overhead_ratio": ratio <= 1.01, "jitter_p99_ms_process": p99 <= 2.0},
    }
    write_json(args.json, payload)
    return 0
