"""`vlash run`: a checkpoint on a LeRobot robot under the wall clock, in any mode.

    vlash run --robot.type=so101_follower --robot.port=/dev/ttyACM0 \\
        --robot.cameras="{front: {type: opencv, index_or_path: 0, width: 640, height: 480, fps: 30}}" \\
        --policy.path=outputs/train/run1 --task="pick up the cube" --mode=vlash

In order: resolve ``--policy.path`` (features, action space and trained offsets, no weights
yet) -> build the robot through LeRobot's registry -> check the robot's features against
the policy's (one error listing every mismatch) -> build the policy once, in an inference
thread or process -> connect -> run the policy on the first observation (a clear error if
it fails; its latency is the first delay estimate) -> the engine's control loop -> always:
the hold action, then disconnect. `main(argv)` returns the exit status (0: ran and
stopped cleanly, 1: stopped by a fault, 2: bad configuration).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vlash.core import features as _features
from vlash.deploy.config import RunConfig, register_lerobot_devices
from vlash.deploy.features import FeatureMismatchError, RobotFeatures, check
from vlash.deploy.loading import PolicyFactory, PolicySource, resolve_source
from vlash.deploy.robot import DeployRobot
from vlash.deploy.signals import stop_on_signals
from vlash.runtime.errors import InferenceError, RuntimeFault
from vlash.runtime.interfaces import InferenceRequest, InferenceResult, RTCGuidance, Worker
from vlash.runtime.monitor import MonitorConfig
from vlash.runtime.timeline import Timeline

log = logging.getLogger("vlash.run")

Status = Literal["completed", "stopped", "fault"]


class PolicyStartError(InferenceError):
    """The policy failed (or returned a wrong chunk) on the robot's first observation."""


@dataclass
class RunResult:
    status: Status
    """completed: the duration elapsed; stopped: by a signal; fault: a runtime fault."""
    exit_code: int
    stop_reason: str | None
    error: str | None
    timeline: Timeline | None
    first_action_s: float | None
    """Seconds from the command (`main`) to the first action from the policy (sent, or
    logged in a dry run); the ticks before it hold."""
    counters: dict[str, int] = field(default_factory=dict)
    report: dict[str, Any] = field(default_factory=dict)


# ---- building -------------------------------------------------------------------------


def connect_server(cfg: RunConfig) -> Any:
    """The RemoteWorker for ``--server`` (handshake done: the policy's metadata)."""
    import ssl

    from vlash.runtime.remote import RemoteWorker

    ctx = None
    if cfg.server_ca is not None:
        ctx = ssl.create_default_context(cafile=cfg.server_ca)
    return RemoteWorker(
        str(cfg.server),
        token=os.environ.get("VLASH_SERVE_TOKEN") or None,
        ssl_context=ctx,
        jpeg_quality=cfg.server_jpeg,
        reconnect_timeout_s=cfg.server_reconnect_s,
        obs_map=cfg.server_obs_map,
        horizon=cfg.server_horizon,
    )


def openpi_source(address: str, robot: RobotFeatures) -> PolicySource:
    """A stock openpi server says nothing of its features: the robot's are taken as the
    policy's (the server refuses or fails on what it cannot read), its actions as absolute
    joint targets (the robot's default action space)."""
    from vlash.policies.features import PolicyFeatures

    feats = PolicyFeatures(
        "openpi",
        state_dim=len(robot.state_names),
        action_dim=len(robot.action_names),
        cameras=dict.fromkeys(robot.cameras),
        num_cameras=len(robot.cameras),
        needs_task=False,
    )
    return PolicySource(address, "openpi", feats, None, None, False)


def remote_source(address: str, metadata: dict[str, Any]) -> PolicySource:
    """What `vlash serve` said about its policy, as a resolved ``--policy.path`` would say it."""
    from vlash.deploy.features import policy_features
    from vlash.runtime.remote import spec_of

    spec = spec_of(metadata)
    offsets = metadata.get("trained_offsets")
    return PolicySource(
        f"{address}:{metadata.get('path', '')}",
        str(metadata.get("policy_type", "")),
        policy_features(dict(metadata.get("config") or {})),
        spec.action_space,
        tuple(int(o) for o in offsets) if isinstance(offsets, list) else None,
        True,
    )


def load_corrector(cfg: RunConfig) -> Any:
    """The A2C2 head of --corrector.path (None without one); ValueError when it was trained
    for another mode than --mode (its chunks would be aligned differently)."""
    if not cfg.corrector.path:
        return None
    from vlash.policies import a2c2

    head = a2c2.load(cfg.corrector.path)
    if head.meta.mode != cfg.mode:
        raise ValueError(
            f"--corrector.path={cfg.corrector.path} was trained for --mode={head.meta.mode}, "
            f"not --mode={cfg.mode}: train one for this mode with vlash train a2c2 "
            f"--mode={cfg.mode}"
        )
    if cfg.quantize != 1.0:
        raise ValueError("--corrector.path runs with --quantize=1 only (it corrects policy steps)")
    return head


def make_worker(cfg: RunConfig, factory: PolicyFactory) -> Worker:
    from vlash.runtime.workers import ProcessWorker, ThreadWorker

    if cfg.worker == "process":
        return ProcessWorker(factory, num_threads=None)
    return ThreadWorker(factory())  # the model is loaded once, here


def warm_up(
    worker: Worker,
    observation: dict[str, Any],
    *,
    rtc: bool,
    execution_horizon: int,
    timeout_s: float,
) -> float:
    """Run the policy on the first observation (twice, and once guided when RTC will be
    used) before the control loop: any failure is one clear error before the first action,
    lazy initialization stays out of the loop, and the last plain call's latency (seconds)
    is returned as the first delay estimate."""
    spec = worker.spec
    obs = dict(observation)
    obs[_features.STATE] = np.asarray(obs[_features.STATE], dtype=np.float32)
    h, a = spec.horizon, spec.action_space.action_dim
    requests = [InferenceRequest(-1, -1, obs), InferenceRequest(-2, -1, obs)]
    if rtc:
        guide = RTCGuidance(np.zeros((1, h, a)), h, 1, min(execution_horizon, h))
        requests.append(InferenceRequest(-3, -1, obs, guide))
    latency = 0.0
    for req in requests:
        t = time.perf_counter()
        res = _wait(worker, req, timeout_s)
        if req.rtc is None:
            latency = time.perf_counter() - t
        if res.error is not None:
            raise PolicyStartError(
                f"the policy failed on the robot's first observation:\n{res.error}"
            )
        shape = None if res.chunk is None else tuple(res.chunk.shape)
        if shape != (1, h, a):
            raise PolicyStartError(
                f"the policy returned a chunk of shape {shape} on the robot's first "
                f"observation, expected [B, H, A] = [1, {h}, {a}]"
            )
    return latency


def _wait(worker: Worker, req: InferenceRequest, timeout_s: float) -> InferenceResult:
    from vlash.runtime.errors import InferenceTimeoutError

    worker.submit(req)
    deadline = time.perf_counter() + timeout_s
    while time.perf_counter() < deadline:
        for res in worker.poll(0):
            if res.request_id == req.request_id:
                return res
        time.sleep(0.001)
    raise InferenceTimeoutError(f"the first inference took longer than {timeout_s:g} s")


# ---- running --------------------------------------------------------------------------


def run(cfg: RunConfig, *, t0: float | None = None) -> RunResult:
    """Run `cfg`; raises FeatureMismatchError / ValueError for a configuration that cannot
    run (before the robot is connected), returns a RunResult otherwise."""
    from lerobot.robots import make_robot_from_config

    from vlash.runtime.adapters import LeRobotRobot
    from vlash.runtime.clock import WallClock
    from vlash.runtime.engine import Engine, EngineConfig

    t0 = time.perf_counter() if t0 is None else t0
    if cfg.robot is None:
        raise ValueError("--robot.type is required (e.g. so101_follower, or vlash_sim)")
    fps = cfg.control_fps()
    remote = connect_server(cfg) if cfg.server else None
    try:
        lerobot_robot = make_robot_from_config(cfg.robot)
        robot_ft = RobotFeatures.of(lerobot_robot, cfg.rename_map)
        if remote is not None and remote.openpi:
            source = openpi_source(str(cfg.server), robot_ft)
        elif remote is not None:
            source = remote_source(str(cfg.server), remote.metadata)
        else:
            source = resolve_source(cfg.policy.path)
        check(robot_ft, source.features, task=cfg.task, rename_map=cfg.rename_map)
    except BaseException:
        if remote is not None:
            remote.close()
        raise
    space = source.action_space or LeRobotRobot.default_action_space(
        list(robot_ft.state_names), list(robot_ft.action_names)
    )
    # the robot clamps each goal near its present position: so does the roll-forward
    space = LeRobotRobot.rate_limited(space, cfg.robot, list(robot_ft.action_names))
    if remote is not None and remote.openpi:
        remote.use_action_space(space)
    engine_cfg = EngineConfig(
        mode=cfg.mode,
        execution_horizon=cfg.execution_horizon,
        quantization=cfg.quantize,
        trained_offsets=source.trained_offsets if cfg.mode == "vlash" else None,
        latency_window=cfg.latency_window,
        latency_percentile=cfg.latency_percentile,
        latency_warmup=cfg.latency_warmup,
        inference_timeout_s=cfg.faults.inference_timeout_s,
        inference_retries=cfg.faults.inference_retries,
        record_states=True,
        # a dry run moves nothing, so no rolled-forward state can come true: nothing to check
        monitor=MonitorConfig(enabled=not cfg.dry_run),
    )
    on_tick = None
    if cfg.display_data:
        from vlash.deploy.display import RerunDisplay

        on_tick = RerunDisplay(list(robot_ft.state_names), list(robot_ft.action_names)).log
    inner = LeRobotRobot(
        lerobot_robot,
        task=cfg.task or None,
        action_space=space,
        rename_map=cfg.rename_map,
        max_frame_reuse=cfg.faults.max_frame_reuse,
    )
    cams = source.features.cameras
    robot = DeployRobot(
        inner,
        dry_run=cfg.dry_run,
        duration_s=cfg.duration,
        keep_keys=None if cams is None else list(cams),
        on_tick=on_tick,
        t0=t0,
    )
    factory = PolicyFactory(
        source, space, cfg.policy.device, cfg.policy.num_steps, cfg.seed, cfg.policy.num_threads
    )
    log.info(
        "policy %s (%s): %s", source.path, source.policy_type, "remote" if remote else "loading"
    )
    corrector = load_corrector(cfg)  # a head of another mode is refused before any start
    worker = remote if remote is not None else make_worker(cfg, factory)
    log.info("policy ready after %.2f s", time.perf_counter() - t0)
    if cfg.mode == "rtc" and not worker.spec.supports_rtc:
        worker.close()
        if remote is not None and remote.openpi:
            raise ValueError(
                "--mode=rtc: a stock openpi server takes no RTC guidance (vlash's extension); "
                "serve the policy with vlash serve, or run sync / naive / vlash"
            )
        raise ValueError(f"--mode=rtc: a {source.policy_type} policy does not support RTC")
    engine: Engine | None = None
    status: Status = "completed"
    error: str | None = None
    with stop_on_signals(robot.request_stop):
        try:
            robot.reset(cfg.seed)  # connects
            log.info("robot connected after %.2f s", time.perf_counter() - t0)
            latency = warm_up(
                worker,
                robot.get_observation(),
                rtc=cfg.mode == "rtc",
                execution_horizon=cfg.execution_horizon,
                timeout_s=cfg.faults.inference_timeout_s,
            )
            if remote is not None:  # from now on (the warm-up calls are not bounded)
                chunk_s = remote.spec.horizon / cfg.quantize / fps
                remote.max_age_s = cfg.server_max_age_s or chunk_s
            delay = max(1, math.ceil(latency * fps))
            log.info(
                "first inference %.1f ms: delay estimate %d ticks at %g Hz; offsets %s",
                latency * 1e3,
                delay,
                fps,
                source.trained_offsets,
            )
            engine_cfg = dataclasses.replace(engine_cfg, initial_delay_steps=delay)
            engine = Engine(robot, worker, engine_cfg, WallClock(fps), corrector=corrector)
            log.info(
                "running %s at %g Hz, K=%d%s%s",
                cfg.mode,
                fps,
                cfg.execution_horizon,
                f" for {cfg.duration:g} s" if cfg.duration else " until Ctrl-C",
                " (dry run: nothing is sent)" if cfg.dry_run else "",
            )
            engine.run(2**62, seed=cfg.seed)
            if robot.stop_reason not in (None, "duration"):
                status = "stopped"
        except RuntimeFault as e:
            status, error = "fault", f"{type(e).__name__}: {e}"
            log.error("stopping on a fault (hold, then disconnect): %s", error)
        finally:  # still under the signal handlers: a second Ctrl-C here exits at once
            if engine is None:
                worker.close()  # the engine closes it once it has run
            robot.finish(
                return_to_initial=cfg.return_to_initial_position,
                fps=fps,
                duration_s=cfg.return_duration_s,
            )
    tl = engine.timeline if engine is not None else None
    first_action_s = None
    first = next((i for i, c in enumerate(tl.chunk_ids) if c >= 0), None) if tl else None
    if tl is not None and first is not None and robot.started_s is not None:
        first_action_s = robot.started_s - t0 + tl.times_s[first]
    counters = {
        "actions": robot.actions,
        "held_ticks": robot.held_ticks,
        "reused_frames": inner.reused_frames,
        "frames_out": inner.frames_out,
        "failed_inferences": tl.failed_inferences if tl else 0,
        "sent_to_robot": 0 if cfg.dry_run else robot.actions,
    }
    if remote is not None:
        counters["reconnects"] = remote.reconnects
        counters["late_replies_discarded"] = remote.late_discarded
        counters["stale_replies_discarded"] = remote.stale_discarded
    result = RunResult(
        status,
        0 if status != "fault" else 1,
        robot.stop_reason,
        error,
        tl,
        first_action_s,
        counters,
    )
    result.report = _report(cfg, source, result, fps)
    return result


def _report(cfg: RunConfig, source: PolicySource, result: RunResult, fps: float) -> dict[str, Any]:
    tl = result.timeline
    inferences = [
        {
            "request_id": r.request_id,
            "start_tick": r.start_tick,
            "end_tick": r.end_tick,
            "delay_estimate": r.delay_estimate,
            "offset": r.offset,
            "latency_ms": None if r.latency_s is None else r.latency_s * 1e3,
            "status": r.status,
        }
        for r in (tl.inferences if tl else [])
    ]
    return {
        "robot": getattr(cfg.robot, "type", None),
        "policy": {"path": source.path, "type": source.policy_type},
        "mode": cfg.mode,
        "fps": fps,
        "status": result.status,
        "stop_reason": result.stop_reason,
        "error": result.error,
        "first_action_s": result.first_action_s,
        "trained_offsets": source.trained_offsets,
        "counters": result.counters,
        "metrics": tl.metrics() if tl else None,
        "inferences": inferences,
    }


def process_age_s() -> float | None:
    """Seconds since this process started (Linux /proc; None elsewhere): the start-up time
    of the command includes the interpreter and the imports before `main`."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return max(0.0, uptime - int(fields[19]) / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


def _summary(result: RunResult) -> str:
    m = result.report.get("metrics") or {}
    c = result.counters
    offsets = sorted({i["offset"] for i in result.report["inferences"] if i["offset"] is not None})
    first = result.first_action_s
    since = result.report.get("first_action_since_process_start_s")
    lines = [
        f"vlash run: {result.status}" + (f" ({result.stop_reason})" if result.stop_reason else ""),
        f"  ticks {m.get('ticks', 0)}, inferences {m.get('inferences', 0)}, actions "
        f"{c['actions']} ({c['sent_to_robot']} sent), stalls {m.get('stall_ticks', 0)}",
        f"  first action {'-' if first is None else f'{first:.2f} s'} after `main` "
        f"({'-' if since is None else f'{since:.2f} s'} after the process started); "
        f"latency mean {_fmt(m.get('latency_ms_mean'))} ms; delay max "
        f"{m.get('delay_ticks_max', '-')} ticks; offsets used {offsets or '-'}",
        f"  faults: frames reused {c['reused_frames']}, camera out {c['frames_out']} ticks "
        f"(held {c['held_ticks']}), inferences failed {c['failed_inferences']}",
    ]
    if result.error:
        lines.append(f"  error: {result.error}")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    return "-" if v is None else f"{v:.1f}"


def parse(argv: Sequence[str]) -> RunConfig:
    from vlash.cli_args import parse as parse_args

    register_lerobot_devices()
    return parse_args(RunConfig, list(argv), prog="vlash run")


def main(argv: Sequence[str] | None = None) -> int:
    """`vlash run [--config_path=FILE.yaml] [--a.b=c ...]`; returns the exit status."""
    t0 = time.perf_counter()
    age = process_age_s()
    if not logging.getLogger().handlers:
        logging.basicConfig(
            level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
        )
    cfg = parse(sys.argv[1:] if argv is None else argv)
    from vlash.deploy.display import DisplayUnavailableError

    try:
        result = run(cfg, t0=t0)
    except (
        FeatureMismatchError,
        ValueError,
        FileNotFoundError,
        ConnectionError,
        DisplayUnavailableError,
    ) as e:
        print(f"vlash run: error: {e}", file=sys.stderr)
        return 2
    if age is not None and result.first_action_s is not None:
        result.report["first_action_since_process_start_s"] = age + result.first_action_s
    print(_summary(result))
    if cfg.json:
        from vlash.report import write_json

        write_json(cfg.json, result.report)
    return result.exit_code
