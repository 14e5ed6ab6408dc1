"""`vlash demo scripted`: a scripted chunk policy tracking a jumping target on a 2-joint
reacher (50 Hz, 60 ms inference by default), in every mode, under the wall clock with a
background worker or under the simulated clock. Prints tracking error, stalls, latency,
reaction latency and chunk-boundary jumps; writes `timeline.png` and `demo.json`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vlash.demo import DemoConfig
from vlash.report import machine, table, write_json

ActionKindName = Literal["delta", "absolute"]

COLUMNS = [
    ("mode", "mode"),
    ("tracking_error", "track err"),
    ("stall_ticks", "stalls"),
    ("latency_ms_mean", "latency ms"),
    ("delay_ticks_mean", "Δ ticks"),
    ("reaction_ms_mean", "reaction ms"),
    ("boundary_discontinuity", "boundary jump"),
    ("within_chunk_step", "in-chunk step"),
    ("jerk_rms", "jerk"),
    ("jitter_p99_ms", "jitter p99 ms"),
]


@dataclass
class ScriptedDemoConfig(DemoConfig):
    fps: float = 50.0
    """Control rate."""
    inference_ms: float = 60.0
    """Compute time per policy call (wall clock)."""
    sim_delay: int = 3
    """Δ under the sim clock: ticks one inference takes."""
    ticks: int = 150
    """Control ticks per mode."""
    horizon: int = 12
    """H: actions per chunk."""
    execution_horizon: int = 4
    """K: actions executed from each chunk."""
    num_joints: int = 2
    """Joints of the reacher."""
    action_kind: ActionKindName = "absolute"
    """Absolute joint targets or delta commands."""
    events: list[int] = field(default_factory=lambda: [50, 100])
    """Ticks at which the target jumps; reaction latency is measured from them."""
    seed: int = 0
    """Seed of the envs, the policy's noise and the delays."""
    out_dir: str = "outputs/demo"
    """Where the table, JSON and GIF go."""
    json: str | None = None
    """Also write the JSON here."""


def run(cfg: ScriptedDemoConfig) -> dict[str, Any]:
    from tqdm import tqdm

    from vlash.runtime.clock import SimClock, WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.interfaces import Clock, Worker
    from vlash.runtime.plot import plot_timelines
    from vlash.runtime.workers import ProcessWorker, SimulatedDelayWorker, ThreadWorker
    from vlash.sim.reacher import JointReacher, ReacherConfig, TrackingPolicy

    rows, timelines = [], {}
    for mode in tqdm(cfg.modes, desc="vlash demo scripted", unit="mode"):
        robot = JointReacher(
            1, ReacherConfig(num_joints=cfg.num_joints, action_kind=cfg.action_kind), seed=cfg.seed
        )
        policy = TrackingPolicy(
            num_joints=cfg.num_joints,
            action_kind=cfg.action_kind,
            chunk_size=cfg.horizon,
            compute_s=cfg.inference_ms / 1e3 if cfg.clock == "wall" else 0.0,
        )
        clock: Clock
        worker: Worker
        if cfg.clock == "wall":
            clock = WallClock(cfg.fps)
            # TrackingPolicy is picklable and is its own factory; it needs no torch
            worker = (
                ProcessWorker(policy, num_threads=None)
                if cfg.worker == "process"
                else ThreadWorker(policy)
            )
        else:
            clock = SimClock(cfg.fps)
            worker = SimulatedDelayWorker(policy, cfg.sim_delay)
        engine = Engine(
            robot, worker, EngineConfig(mode=mode, execution_horizon=cfg.execution_horizon), clock
        )
        tl = engine.run(cfg.ticks, events=cfg.events, seed=cfg.seed)
        m = tl.metrics()
        m["tracking_error"] = robot.tracking_error()
        rows.append(m)
        timelines[mode] = tl
    out = Path(cfg.out_dir)
    latency = (
        f"inference {cfg.inference_ms:g} ms"
        if cfg.clock == "wall"
        else f"Δ = {cfg.sim_delay} ticks"
    )
    plot = plot_timelines(
        timelines,
        out / "timeline.png",
        title=f"vlash demo scripted: {cfg.clock} clock, {cfg.fps:g} Hz, {latency}, "
        f"K={cfg.execution_horizon}, H={cfg.horizon}",
    )
    print(table(rows, COLUMNS))
    print(f"\ntimeline plot: {plot}")
    payload = {"config": dataclasses.asdict(cfg), "machine": machine(), "results": rows}
    write_json(cfg.json or out / "demo.json", payload)
    return payload
