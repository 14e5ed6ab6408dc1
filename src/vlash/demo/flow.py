"""`vlash demo`: Sync, Naive, VLASH and RTC under the wall clock with real background
inference, on the shipped flow checkpoints. No hardware, no download.

The shipped flow-mixer checkpoints (the RTC paper's H=8 chunking flow policy on the goalie
task, `src/vlash/assets/`: one trained with VLASH offsets for VLASH, one without for Sync /
Naive / RTC, as in `vlash bench delays`) run in a separate process on a batch of simulated
envs of their task (20 Hz). Each inference is padded to at least `inference_ms` (the latency
of a large VLA; the tiny policy itself needs a few ms), so the next chunk lands several
control ticks after its observation, as on a real robot. Prints success, stalls, measured
latency, reaction latency to injected disturbances and the chunk-boundary jump, and writes
`timeline.png`, `rollout.gif` (every mode side by side) and `demo.json`.

The shipped checkpoints are produced by (see docs/getting-started.md):

    python -m vlash.bench.delays_train --tasks goalie --disturbance 1 --out src/vlash/assets
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vlash.demo import DemoConfig
from vlash.report import machine, table, write_json

ASSETS = Path(__file__).parent.parent / "assets"
DEFAULT_CHECKPOINT = ASSETS / "goalie-delta-offsets"
"""VLASH's checkpoint (trained with offsets 0..4)."""
DEFAULT_BASELINE_CHECKPOINT = ASSETS / "goalie-delta-plain"
"""The same policy trained without offsets: Sync, Naive and RTC (as in `vlash bench delays`)."""

COLUMNS = [
    ("mode", "mode"),
    ("success", "success"),
    ("stall_ticks", "stalls"),
    ("latency_ms_mean", "latency ms"),
    ("compute_ms_mean", "compute ms"),
    ("delay_ticks_mean", "Δ ticks"),
    ("reaction_ms_mean", "reaction ms"),
    ("boundary_discontinuity", "boundary jump"),
    ("within_chunk_step", "in-chunk step"),
    ("jitter_p99_ms", "jitter p99 ms"),
]


@dataclass
class FlowDemoConfig(DemoConfig):
    checkpoint: str | None = None
    """VLASH's checkpoint directory, trained with offsets (default: the shipped one)."""
    baseline_checkpoint: str | None = None
    """Checkpoint for sync / naive / rtc (default: the shipped no-offset one when
    `checkpoint` is the default, else `checkpoint`)."""
    task: str | None = None
    """Task to run (default: the checkpoint's; another task is refused)."""
    num_envs: int = 64
    """Envs stepped in lockstep (success is averaged over them)."""
    gif_envs: int = 4
    """Envs shown per mode in the GIF (0: no GIF)."""
    fps: float | None = None
    """Control rate (default: the task's own rate, 20 Hz)."""
    inference_ms: float = 140.0
    """Minimum latency per call (about 3 ticks at 20 Hz)."""
    sim_delay: int = 3
    """Δ under the sim clock: ticks one inference takes."""
    ticks: int | None = None
    """Default: one episode."""
    execution_horizon: int = 4
    """K: actions executed from each chunk."""
    events: list[int] = field(default_factory=lambda: [12, 24, 36])
    """Ticks at which a kick is injected; reaction latency is measured from them."""
    seed: int = 0
    """Seed of the envs, the policy's noise and the delays."""
    out_dir: str = "outputs/demo"
    """Where the table, JSON and GIF go."""
    json: str | None = None
    """Also write the JSON here."""


def _load(path: str | Path, **kw: Any) -> tuple[Any, Any]:
    """(policy, checkpoint metadata: a `PolicyMeta`) through the package's checkpoint loader."""
    from vlash.policies import pretrained

    return pretrained.load(path, **kw)


@dataclass(frozen=True)
class FlowPolicyFactory:
    """Picklable: builds the padded checkpoint policy (in the inference process)."""

    checkpoint: str
    task: str
    action_kind: str
    min_s: float

    def __call__(self) -> Any:
        from vlash.policies.padded import PaddedLatency

        policy, _ = _load(
            self.checkpoint, task=self.task, action_kind=self.action_kind, num_threads=1
        )
        warm_up(policy)
        return PaddedLatency(policy, self.min_s)


def warm_up(policy: Any) -> None:
    """One plain and one RTC-guided call before the control loop starts: the first autograd
    call imports and initializes lazily (seconds without cached bytecode), which would
    otherwise land in the first guided inference and starve the robot."""
    from vlash.core import features
    from vlash.runtime.interfaces import RTCGuidance

    cfg = policy.cfg
    obs = {
        features.STATE: np.zeros((1, cfg.state_dim)),
        features.ENV_STATE: np.zeros((1, cfg.env_dim)),
    }
    policy.infer(obs)
    policy.infer(obs, RTCGuidance(np.zeros((1, cfg.horizon, cfg.action_dim)), cfg.horizon, 1, 1))


class RecordingTask:
    """Delegates to an ArmTask and snapshots the first `keep` envs after each tick, so the
    frames are rendered after the run (rendering in the control loop would eat the control
    period)."""

    def __init__(self, task: Any, keep: int):
        self.task = task
        self.keep = keep
        self.snapshots: list[dict[str, np.ndarray]] = []

    @property
    def num_envs(self) -> int:
        return self.task.num_envs

    @property
    def action_space(self) -> Any:
        return self.task.action_space

    def _snap(self) -> None:
        if self.keep:
            self.snapshots.append(self.task.snapshot(self.keep))

    def reset(self, seed: int | None = None) -> None:
        self.task.reset(seed)
        self.snapshots.clear()
        self._snap()

    def get_observation(self) -> dict[str, Any]:
        return self.task.get_observation()

    def send_action(self, action: np.ndarray) -> None:
        self.task.send_action(action)
        self._snap()

    def done(self) -> np.ndarray:
        return self.task.done()

    def success(self) -> np.ndarray:
        return self.task.success()

    def inject_event(self) -> None:
        self.task.inject_event()


def render_snapshots(
    task_name: str, task_config: Any, snapshots: list[dict[str, np.ndarray]], size: int = 96
) -> tuple[np.ndarray, np.ndarray]:
    """(frames [T, keep, S, S, 3] uint8, status [T, keep] int: 0 running, 1 success,
    -1 failure) from RecordingTask snapshots."""
    from vlash.sim import tasks as _tasks

    if not snapshots:
        return np.zeros((0, 0, size, size, 3), dtype=np.uint8), np.zeros((0, 0), dtype=int)
    keep = len(next(iter(snapshots[0].values())))
    cfg = dataclasses.replace(task_config, render=True, image_size=size)
    viewer = _tasks.make_task(task_name, keep, config=cfg, disturbance=0.0)
    frames, status = [], []
    for snap in snapshots:
        viewer.load_snapshot(snap)
        frames.append(viewer.render())
        status.append(np.where(viewer.done(), np.where(viewer.success(), 1, -1), 0))
    return np.stack(frames), np.stack(status)


def run(cfg: FlowDemoConfig) -> dict[str, Any]:
    from tqdm import tqdm

    from vlash.demo.gif import write_gif
    from vlash.runtime.clock import SimClock, WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.interfaces import Clock, Worker
    from vlash.runtime.plot import plot_timelines
    from vlash.runtime.workers import ProcessWorker, SimulatedDelayWorker, ThreadWorker
    from vlash.sim import tasks as _tasks

    ckpt = Path(cfg.checkpoint) if cfg.checkpoint else DEFAULT_CHECKPOINT
    if cfg.baseline_checkpoint:
        base_ckpt = Path(cfg.baseline_checkpoint)
    else:
        base_ckpt = DEFAULT_BASELINE_CHECKPOINT if not cfg.checkpoint else ckpt
    # validate in this process first: clear errors before anything is spawned
    policy, meta = _load(ckpt, num_threads=1)
    task_name = cfg.task or (meta.sim_task.task if meta.sim_task else "")
    _tasks.task_classes(task_name)  # unknown task: error listing the valid ones
    action_kind = meta.action_kind
    policies, metas = {}, {}
    for role, path in (("vlash", ckpt), ("baseline", base_ckpt)):
        policies[role], metas[role] = _load(path, task=task_name, action_kind=action_kind)
        if cfg.clock == "sim":
            warm_up(policies[role])
    policy, meta = policies["vlash"], metas["vlash"]
    task_cfg = _tasks.task_classes(task_name)[0].config_cls()
    fps = cfg.fps or 1.0 / task_cfg.dt
    if not math.isclose(fps * task_cfg.dt, 1.0, rel_tol=1e-6) and cfg.clock == "wall":
        raise ValueError(
            f"task {task_name} runs at {1 / task_cfg.dt:g} Hz; fps={fps:g} would not be real time"
        )
    inference_ms = cfg.inference_ms
    period_ms = 1e3 / fps
    expected_delay = (
        cfg.sim_delay if cfg.clock == "sim" else max(1, math.ceil(inference_ms / period_ms))
    )
    horizon = policy.horizon
    for mode in cfg.modes:
        kmax = horizon - expected_delay if mode in ("naive", "rtc") else horizon
        if not 1 <= cfg.execution_horizon <= kmax:
            raise ValueError(
                f"mode {mode} cannot run K={cfg.execution_horizon} with H={horizon} and an "
                f"expected delay of {expected_delay} ticks: valid K: 1..{kmax}"
            )
    events = cfg.events
    ticks = cfg.ticks or task_cfg.episode_steps + 1
    offsets = meta.trained_offsets
    # the world the policy was trained in
    disturbance = meta.sim_task.disturbance if meta.sim_task else 1.0
    factories = {
        role: FlowPolicyFactory(str(path), task_name, action_kind, inference_ms / 1e3)
        for role, path in (("vlash", ckpt), ("baseline", base_ckpt))
    }

    rows, timelines, frames, outcomes = [], {}, {}, {}
    workers: dict[str, Worker] = {}
    """One inference worker per checkpoint role, started once and reused by every mode
    (a process worker takes seconds to start); the engines do not close them, we do."""
    bar = tqdm(cfg.modes, desc=f"vlash demo ({task_name}, {cfg.clock} clock)", unit="mode")
    try:
        for mode in bar:
            task = _tasks.make_task(
                task_name, cfg.num_envs, action_kind, cfg.seed, disturbance=disturbance
            )
            robot = RecordingTask(task, min(cfg.gif_envs, cfg.num_envs))
            role = "vlash" if mode == "vlash" else "baseline"
            factory = factories[role]
            clock: Clock
            if role not in workers:
                bar.set_postfix_str(f"{mode}: starting the {role} inference worker")
                if cfg.clock == "sim":
                    workers[role] = SimulatedDelayWorker(policies[role], cfg.sim_delay)
                elif cfg.worker == "process":
                    workers[role] = ProcessWorker(factory, num_threads=1)
                else:
                    workers[role] = ThreadWorker(factory())
            clock = WallClock(fps) if cfg.clock == "wall" else SimClock(fps)
            engine = Engine(
                robot,
                workers[role],
                EngineConfig(
                    mode=mode,
                    execution_horizon=cfg.execution_horizon,
                    trained_offsets=offsets if mode == "vlash" else None,
                    initial_delay_steps=expected_delay,
                ),
                clock,
                owns_worker=False,
            )
            bar.set_postfix_str(f"{mode}: running {ticks} ticks at {fps:g} Hz")
            tl = engine.run(ticks, events=events, seed=cfg.seed)
            m = tl.metrics()
            m["success"] = float(task.success().mean())
            rows.append(m)
            timelines[mode] = tl
            if robot.keep:
                frames[mode], outcomes[mode] = render_snapshots(
                    task_name, task_cfg, robot.snapshots
                )
    finally:
        for w in workers.values():
            w.close()
    bar.close()
    out = Path(cfg.out_dir)
    latency = f"inference >= {inference_ms:g} ms" if cfg.clock == "wall" else f"Δ = {cfg.sim_delay}"
    plot = plot_timelines(
        timelines,
        out / "timeline.png",
        title=f"vlash demo: {task_name}, {cfg.clock} clock, {fps:g} Hz, {latency}, "
        f"K={cfg.execution_horizon}, H={horizon} (env 0, joint 0)",
    )
    labels = {r["mode"]: f"{100 * r['success']:.0f}% of {cfg.num_envs}" for r in rows}
    gif = write_gif(out / "rollout.gif", frames, outcomes, fps, labels) if frames else None
    print(table(rows, COLUMNS))
    print(f"\ntimeline plot: {plot}")
    if gif:
        print(f"animated rollout: {gif}")
    payload = {
        "config": dataclasses.asdict(cfg)
        | {"checkpoint": str(ckpt), "baseline_checkpoint": str(base_ckpt), "task": task_name},
        "checkpoints": {role: m.to_dict() for role, m in metas.items()},
        "machine": machine(),
        "results": rows,
    }
    write_json(cfg.json or out / "demo.json", payload)
    return payload
