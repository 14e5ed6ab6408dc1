"""`vlash demo`: Sync, Naive, VLASH and RTC under the wall clock with real background
inference. No hardware, no download.

Default (`--policy=flow`): the shipped flow-mixer checkpoints (the RTC paper's H=8 chunking
flow policy on the goalie task, `src/vlash/assets/`: one trained with VLASH offsets for
VLASH, one without for Sync / Naive / RTC, as in `vlash bench delays`) run in a separate
process on a batch of simulated envs of their task (20 Hz). Each inference is padded to at
least `inference_ms` (the latency of a large VLA; the tiny policy itself needs a few ms),
so the next chunk lands several control ticks after its observation, as on a real robot.
Prints success, stalls, measured latency, reaction latency to injected disturbances and
the chunk-boundary jump, and writes `timeline.png`, `rollout.gif` (every mode side by side) and `demo.json`.

`--policy=scripted`: the original demo, a scripted chunk policy tracking a jumping target
on a 2-joint reacher at 50 Hz (tracking error instead of success).

The shipped checkpoints are produced by (see README):

    python -m vlash.bench.delays_train --tasks goalie --out src/vlash/assets
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vlash.report import machine, table, write_json
from vlash.runtime.modes import MODES

ASSETS = Path(__file__).parent / "assets"
DEFAULT_CHECKPOINT = ASSETS / "goalie-delta-offsets"
"""VLASH's checkpoint (trained with offsets 0..4)."""
DEFAULT_BASELINE_CHECKPOINT = ASSETS / "goalie-delta-plain"
"""The same policy trained without offsets: Sync, Naive and RTC (as in `vlash bench delays`)."""
POLICIES = ("flow", "scripted")


@dataclass
class DemoConfig:
    policy: str = "flow"
    """flow: the shipped flow-mixer checkpoint on its task; scripted: reacher + scripted policy."""
    modes: list[str] = field(default_factory=lambda: list(MODES))
    clock: str = "wall"
    """wall: real background inference; sim: inference takes exactly `sim_delay` ticks."""
    worker: str = "process"
    """process | thread (wall clock only)."""
    checkpoint: str | None = None
    """flow: VLASH's checkpoint directory, trained with offsets (default: the shipped one)."""
    baseline_checkpoint: str | None = None
    """flow: checkpoint for sync / naive / rtc (default: the shipped no-offset one when
    `checkpoint` is the default, else `checkpoint`)."""
    task: str | None = None
    """flow: task to run (default: the checkpoint's; another task is refused)."""
    num_envs: int = 64
    """flow: envs stepped in lockstep (success is averaged over them)."""
    gif_envs: int = 4
    """flow: envs shown per mode in the GIF (0: no GIF)."""
    fps: float | None = None
    """Control rate (default: 50 scripted; the task's own rate, 20 Hz, for flow)."""
    inference_ms: float | None = None
    """Scripted: compute time per call (default 60). Flow: minimum latency per call
    (default 140 ms, about 3 ticks at 20 Hz)."""
    sim_delay: int = 3
    ticks: int | None = None
    """default: 150 scripted; one episode for flow."""
    horizon: int = 12
    """scripted only (the flow checkpoint has H=8)."""
    execution_horizon: int = 4
    num_joints: int = 2
    action_kind: str = "absolute"
    """scripted only (the flow checkpoint's action kind is in its config)."""
    events: list[int] | None = None
    """Ticks at which a disturbance is injected (target jump / kick); reaction latency is
    measured from them. Default: [50, 100] scripted, [12, 24, 36] flow."""
    seed: int = 0
    out_dir: str = "outputs/demo"
    json: str | None = None


SCRIPTED_COLUMNS = [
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
COLUMNS = SCRIPTED_COLUMNS  # backwards-compatible name

FLOW_COLUMNS = [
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


def _check_choice(name: str, value: Any, valid) -> None:
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid: {list(valid)}")


def run_demo(cfg: DemoConfig) -> dict:
    _check_choice("policy", cfg.policy, POLICIES)
    bad = [m for m in cfg.modes if m not in MODES]
    if bad:
        raise ValueError(f"unknown modes {bad}; valid: {list(MODES)}")
    _check_choice("clock", cfg.clock, ("wall", "sim"))
    _check_choice("worker", cfg.worker, ("process", "thread"))
    if cfg.policy == "scripted":
        return _run_scripted(cfg)
    return _run_flow(cfg)


# ---- flow policy on a dynamic task -------------------------------------------------------
@dataclass(frozen=True)
class PaddedLatency:
    """Wraps a ChunkPolicy so each call takes at least `min_s` (wall clock): the latency of
    a large model, with the real computation inside."""

    policy: Any
    min_s: float

    @property
    def horizon(self) -> int:
        return self.policy.horizon

    @property
    def action_space(self):
        return self.policy.action_space

    @property
    def supports_rtc(self) -> bool:
        return self.policy.supports_rtc

    def infer(self, observation, rtc=None) -> np.ndarray:
        t0 = time.perf_counter()
        chunk = self.policy.infer(observation, rtc)
        left = self.min_s - (time.perf_counter() - t0)
        if left > 0:
            time.sleep(left)
        return chunk


@dataclass(frozen=True)
class FlowPolicyFactory:
    """Picklable: builds the padded checkpoint policy (in the inference process)."""

    checkpoint: str
    task: str
    action_kind: str
    min_s: float

    def __call__(self) -> PaddedLatency:
        from vlash.policies import flow_mixer as fm

        policy, _ = fm.load_checkpoint(
            self.checkpoint, task=self.task, action_kind=self.action_kind, num_threads=1
        )
        warm_up(policy)
        return PaddedLatency(policy, self.min_s)


def warm_up(policy) -> None:
    """One plain and one RTC-guided call before the control loop starts: the first autograd
    call imports and initializes lazily (seconds without cached bytecode), which would
    otherwise land in the first guided inference and starve the robot."""
    from vlash.core import features
    from vlash.policies.base import RTCGuidance

    cfg = policy.cfg
    obs = {
        features.STATE: np.zeros((1, cfg.state_dim)),
        features.ENV_STATE: np.zeros((1, cfg.env_dim)),
    }
    policy.infer(obs)
    policy.infer(obs, RTCGuidance(np.zeros((1, cfg.horizon, cfg.action_dim)), cfg.horizon, 1, 1))


class RecordingTask:
    """Delegates to an ArmTask; after each tick snapshots the per-env arrays of the first
    `keep` envs so frames can be rendered after the run (rendering in the control loop
    would eat the control period)."""

    def __init__(self, task, keep: int):
        self.task = task
        self.keep = keep
        self.snapshots: list[dict[str, np.ndarray]] = []

    num_envs = property(lambda self: self.task.num_envs)
    action_space = property(lambda self: self.task.action_space)

    def _snap(self) -> None:
        if self.keep:
            n = self.task.num_envs
            self.snapshots.append(
                {
                    k: v[: self.keep].copy()
                    for k, v in vars(self.task).items()
                    if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n
                }
            )

    def reset(self, seed=None) -> None:
        self.task.reset(seed)
        self.snapshots.clear()
        self._snap()

    def get_observation(self):
        return self.task.get_observation()

    def send_action(self, action) -> None:
        self.task.send_action(action)
        self._snap()

    def done(self):
        return self.task.done()

    def success(self):
        return self.task.success()

    def inject_event(self) -> None:
        self.task.inject_event()


def render_snapshots(task_name: str, task_config, snapshots, size: int = 96):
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
        for k, v in snap.items():
            setattr(viewer, k, v)
        frames.append(viewer.render())
        status.append(np.where(viewer.done(), np.where(viewer.success(), 1, -1), 0))
    return np.stack(frames), np.stack(status)


def write_gif(
    path: Path,
    frames: dict[str, np.ndarray],
    status: dict[str, np.ndarray],
    fps: float,
    labels: dict[str, str] | None = None,
) -> Path:
    """One row per mode, `keep` envs per row, a border turning green/red when an env ends
    in success/failure. frames[mode]: [T, keep, S, S, 3]; status[mode]: [T, keep]."""
    from PIL import Image, ImageDraw

    modes = list(frames)
    t_max = max(len(f) for f in frames.values())
    keep, size = frames[modes[0]].shape[1], frames[modes[0]].shape[2]
    label_w, pad = 70, 4
    width = label_w + keep * (size + pad)
    height = len(modes) * (size + pad) + 18
    images = []
    for t in range(t_max):
        canvas = Image.new("RGB", (width, height), (255, 255, 255))
        draw = ImageDraw.Draw(canvas)
        draw.text((4, 3), f"tick {t}", fill=(0, 0, 0))
        for r, mode in enumerate(modes):
            f = frames[mode]
            ti = min(t, len(f) - 1)
            y = 18 + r * (size + pad)
            draw.text((4, y + size // 2 - 12), mode, fill=(0, 0, 0))
            if labels and mode in labels:
                draw.text((4, y + size // 2 + 2), labels[mode], fill=(90, 90, 90))
            for e in range(keep):
                x = label_w + e * (size + pad)
                canvas.paste(Image.fromarray(f[ti, e]), (x, y))
                if status[mode][ti, e]:
                    color = (40, 170, 40) if status[mode][ti, e] > 0 else (210, 40, 40)
                    draw.rectangle([x, y, x + size - 1, y + size - 1], outline=color, width=3)
        images.append(canvas)
    images += [images[-1]] * int(fps)  # hold the last frame for a second
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def _run_flow(cfg: DemoConfig) -> dict:
    from tqdm import tqdm

    from vlash.bench.delays_train import checkpoint_disturbance
    from vlash.policies import flow_mixer as fm
    from vlash.runtime.clock import SimClock, WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.plot import plot_timelines
    from vlash.runtime.workers import ProcessWorker, SimulatedDelayWorker, ThreadWorker
    from vlash.sim import tasks as _tasks

    ckpt = Path(cfg.checkpoint) if cfg.checkpoint else DEFAULT_CHECKPOINT
    if cfg.baseline_checkpoint:
        base_ckpt = Path(cfg.baseline_checkpoint)
    else:
        base_ckpt = DEFAULT_BASELINE_CHECKPOINT if not cfg.checkpoint else ckpt
    # validate in this process first: clear errors before anything is spawned
    policy, meta = fm.load_checkpoint(ckpt, num_threads=1)
    task_name = cfg.task or meta["task"]
    _tasks.task_classes(task_name)  # unknown task: error listing the valid ones
    action_kind = meta["action_kind"]
    policies, metas = {}, {}
    for role, path in (("vlash", ckpt), ("baseline", base_ckpt)):
        policies[role], metas[role] = fm.load_checkpoint(
            path, task=task_name, action_kind=action_kind
        )
        if cfg.clock == "sim":
            warm_up(policies[role])
    policy, meta = policies["vlash"], metas["vlash"]
    task_cfg = _tasks.task_classes(task_name)[0].config_cls()
    fps = cfg.fps or 1.0 / task_cfg.dt
    if not math.isclose(fps * task_cfg.dt, 1.0, rel_tol=1e-6) and cfg.clock == "wall":
        raise ValueError(
            f"task {task_name} runs at {1 / task_cfg.dt:g} Hz; fps={fps:g} would not be real time"
        )
    inference_ms = 140.0 if cfg.inference_ms is None else cfg.inference_ms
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
    events = cfg.events if cfg.events is not None else [12, 24, 36]
    ticks = cfg.ticks or task_cfg.episode_steps + 1
    offsets = tuple(meta.get("trained_offsets") or ()) or None
    disturbance = checkpoint_disturbance(meta)  # the world the policy was trained in
    factories = {
        role: FlowPolicyFactory(str(path), task_name, action_kind, inference_ms / 1e3)
        for role, path in (("vlash", ckpt), ("baseline", base_ckpt))
    }

    rows, timelines, frames, outcomes = [], {}, {}, {}
    bar = tqdm(cfg.modes, desc=f"vlash demo ({task_name}, {cfg.clock} clock)", unit="mode")
    for mode in bar:
        bar.set_postfix_str(f"{mode}: starting the inference worker")
        task = _tasks.make_task(
            task_name, cfg.num_envs, action_kind, cfg.seed, disturbance=disturbance
        )
        robot = RecordingTask(task, min(cfg.gif_envs, cfg.num_envs))
        role = "vlash" if mode == "vlash" else "baseline"
        factory = factories[role]
        if cfg.clock == "wall":
            clock = WallClock(fps)
            worker = (
                ProcessWorker(factory, num_threads=1)
                if cfg.worker == "process"
                else ThreadWorker(factory())
            )
        else:
            clock = SimClock(fps)
            worker = SimulatedDelayWorker(policies[role], cfg.sim_delay)
        engine = Engine(
            robot,
            worker,
            EngineConfig(
                mode=mode,
                execution_horizon=cfg.execution_horizon,
                trained_offsets=offsets if mode == "vlash" else None,
                initial_delay_steps=expected_delay,
            ),
            clock,
        )
        bar.set_postfix_str(f"{mode}: running {ticks} ticks at {fps:g} Hz")
        tl = engine.run(ticks, events=events, seed=cfg.seed)
        m = tl.metrics()
        m["success"] = float(task.success().mean())
        rows.append(m)
        timelines[mode] = tl
        if robot.keep:
            frames[mode], outcomes[mode] = render_snapshots(task_name, task_cfg, robot.snapshots)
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
    print(table(rows, FLOW_COLUMNS))
    print(f"\ntimeline plot: {plot}")
    if gif:
        print(f"animated rollout: {gif}")
    payload = {
        "config": dataclasses.asdict(cfg)
        | {"checkpoint": str(ckpt), "baseline_checkpoint": str(base_ckpt), "task": task_name},
        "checkpoints": metas,
        "machine": machine(),
        "results": rows,
    }
    write_json(cfg.json or out / "demo.json", payload)
    return payload


# ---- the scripted reacher demo ----------------------------------------------------------
def _run_scripted(cfg: DemoConfig) -> dict:
    from tqdm import tqdm

    from vlash.runtime.clock import SimClock, WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.plot import plot_timelines
    from vlash.runtime.workers import make_worker
    from vlash.sim.reacher import JointReacher, ReacherConfig, TrackingPolicy

    fps = cfg.fps or 50.0
    inference_ms = 60.0 if cfg.inference_ms is None else cfg.inference_ms
    events = cfg.events if cfg.events is not None else [50, 100]
    ticks = cfg.ticks or 150
    rows, timelines = [], {}
    for mode in tqdm(cfg.modes, desc="vlash demo", unit="mode"):
        robot = JointReacher(
            1, ReacherConfig(num_joints=cfg.num_joints, action_kind=cfg.action_kind), seed=cfg.seed
        )
        policy = TrackingPolicy(
            num_joints=cfg.num_joints,
            action_kind=cfg.action_kind,
            chunk_size=cfg.horizon,
            compute_s=inference_ms / 1e3 if cfg.clock == "wall" else 0.0,
        )
        if cfg.clock == "wall":
            clock = WallClock(fps)
            worker = (
                make_worker(cfg.worker, policy, num_threads=None)
                if cfg.worker == "process"
                else make_worker(cfg.worker, policy)
            )
        else:
            clock = SimClock(fps)
            worker = make_worker("sim", policy, delay_steps=cfg.sim_delay)
        engine = Engine(
            robot, worker, EngineConfig(mode=mode, execution_horizon=cfg.execution_horizon), clock
        )
        tl = engine.run(ticks, events=events, seed=cfg.seed)
        m = tl.metrics()
        m["tracking_error"] = robot.tracking_error()
        rows.append(m)
        timelines[mode] = tl
    out = Path(cfg.out_dir)
    plot = plot_timelines(
        timelines,
        out / "timeline.png",
        title=f"vlash demo: {cfg.clock} clock, {fps:g} Hz, "
        + (
            f"inference {inference_ms:g} ms"
            if cfg.clock == "wall"
            else f"Δ = {cfg.sim_delay} ticks"
        )
        + f", K={cfg.execution_horizon}, H={cfg.horizon}",
    )
    print(table(rows, SCRIPTED_COLUMNS))
    print(f"\ntimeline plot: {plot}")
    payload = {"config": dataclasses.asdict(cfg), "machine": machine(), "results": rows}
    write_json(cfg.json or out / "demo.json", payload)
    return payload
