"""`vlash demo`: the four inference modes on the built-in simulated robot, with real
background inference under the wall clock. No hardware, no download.

The scripted policy takes `inference_ms` per call in a separate process while the control
loop runs at `fps`, so inference spans several control ticks, as on a real robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from vlash.report import machine, table, write_json
from vlash.runtime.modes import MODES


@dataclass
class DemoConfig:
    modes: list[str] = field(default_factory=lambda: list(MODES))
    clock: str = "wall"
    """wall: real background inference; sim: inference takes exactly `sim_delay` ticks."""
    worker: str = "process"
    """process | thread (wall clock only)."""
    fps: float = 50.0
    inference_ms: float = 60.0
    sim_delay: int = 3
    ticks: int = 150
    horizon: int = 12
    execution_horizon: int = 4
    num_joints: int = 2
    action_kind: str = "absolute"
    events: list[int] = field(default_factory=lambda: [50, 100])
    """Ticks at which the target jumps (reaction latency is measured from them)."""
    seed: int = 0
    out_dir: str = "outputs/demo"
    json: str | None = None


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


def run_demo(cfg: DemoConfig) -> dict:
    from pathlib import Path

    from tqdm import tqdm

    from vlash.runtime.clock import SimClock, WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.plot import plot_timelines
    from vlash.runtime.workers import make_worker
    from vlash.sim.reacher import JointReacher, ReacherConfig, TrackingPolicy

    bad = [m for m in cfg.modes if m not in MODES]
    if bad:
        raise ValueError(f"unknown modes {bad}; valid: {list(MODES)}")
    if cfg.clock not in ("wall", "sim"):
        raise ValueError(f"unknown clock {cfg.clock!r}; valid: ['wall', 'sim']")
    rows, timelines = [], {}
    for mode in tqdm(cfg.modes, desc="vlash demo", unit="mode"):
        robot = JointReacher(
            1, ReacherConfig(num_joints=cfg.num_joints, action_kind=cfg.action_kind), seed=cfg.seed
        )
        policy = TrackingPolicy(
            num_joints=cfg.num_joints,
            action_kind=cfg.action_kind,
            chunk_size=cfg.horizon,
            compute_s=cfg.inference_ms / 1e3 if cfg.clock == "wall" else 0.0,
        )
        if cfg.clock == "wall":
            clock = WallClock(cfg.fps)
            worker = (
                make_worker(cfg.worker, policy, num_threads=None)
                if cfg.worker == "process"
                else make_worker(cfg.worker, policy)
            )
        else:
            clock = SimClock(cfg.fps)
            worker = make_worker("sim", policy, delay_steps=cfg.sim_delay)
        engine = Engine(
            robot, worker, EngineConfig(mode=mode, execution_horizon=cfg.execution_horizon), clock
        )
        tl = engine.run(cfg.ticks, events=cfg.events, seed=cfg.seed)
        m = tl.metrics()
        m["tracking_error"] = robot.tracking_error()
        rows.append(m)
        timelines[mode] = tl
    out = Path(cfg.out_dir)
    plot = plot_timelines(
        timelines,
        out / "timeline.png",
        title=f"vlash demo: {cfg.clock} clock, {cfg.fps:g} Hz, "
        + (
            f"inference {cfg.inference_ms:g} ms"
            if cfg.clock == "wall"
            else f"Δ = {cfg.sim_delay} ticks"
        )
        + f", K={cfg.execution_horizon}, H={cfg.horizon}",
    )
    print(table(rows, COLUMNS))
    print(f"\ntimeline plot: {plot}")
    payload = {"config": cfg.__dict__, "machine": machine(), "results": rows}
    write_json(cfg.json or out / "demo.json", payload)
    return payload
