"""`vlash bench serve [--quick] [--json FILE]`: remote inference on loopback, vlash's
`vlash serve` + RemoteWorker beside LeRobot 0.6.1's PolicyServer + RobotClient.

Like for like: both serve the same tiny random SmolVLA checkpoint (the anchor harness's
``_build`` recipe, ../shared/anchors/lerobot_async/harness.py; 6-D state / action, chunk 10,
one camera of 224x224 and of 64x64, one torch thread), both drive the harness's simulated
arm (its ``AnchorSimArm``) at 50 Hz, and both overheads are per request: observation ->
action minus the server's own policy call for that request (vlash: the RemoteWorker's round
trip minus LeRobot's preprocessor + model + postprocessor as the server timed them;
LeRobot: the harness's raw records, chunk received - observation captured, minus its
``_predict_action_chunk`` time for that observation). LeRobot runs in the harness's venv
(lerobot[async]) as a subprocess of the same invocation; without that venv the model is
built with this venv and LeRobot's figures come from the anchor's results, marked
``"measured_in_this_run": false``; without the harness at all, a tiny small_vla padded to
``--model_ms`` stands in. Then: 1, 4 and 16 clients on one server (bounded request loops),
malformed / oversized / unauthenticated messages, and a server kill -9'd mid-run (on the
small_vla, which restarts in about a second). Every process started here is ended by its pid.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlash.cli_args import parse
from vlash.report import machine, write_json
from vlash.runtime import wire
from vlash.runtime.lifetime import kill_with_parent

HARNESS = Path(
    os.environ.get("VLASH_LEROBOT_HARNESS", "/work/shared/anchors/lerobot_async/harness.py")
)
HARNESS_PYTHON = Path(
    os.environ.get("VLASH_LEROBOT_PYTHON", str(HARNESS.parent / ".venv/bin/python"))
)


def anchor_usable() -> bool:
    """The harness exists and can build its model: with its own venv, or with this one when
    it has LeRobot's async extra (grpcio). A fresh clone has neither venv nor grpcio: the
    bench then serves a padded small_vla and reports LeRobot's recorded figures."""
    import importlib.util

    return HARNESS.exists() and (
        HARNESS_PYTHON.exists() or importlib.util.find_spec("grpc") is not None
    )


FPS = 50.0
CHUNK = 10
EXECUTION_HORIZON = 4
"""Actions run per chunk before the next request (the engine's default; LeRobot's client
sends at queue <= 5 of 10): with ~60-80 ms per chunk on this CPU a reply has 6 ticks."""
TASK = "pick the red cube"  # the harness's default task (in its tiny tokenizer's vocabulary)


def harness_env(workdir: Path) -> dict[str, str]:
    """Offline, with the hub caches inside `workdir` (as the harness runs its children)."""
    return dict(
        os.environ,
        HF_HUB_OFFLINE="1",
        TRANSFORMERS_OFFLINE="1",
        HF_HOME=str(workdir / "hf_home"),
        HF_LEROBOT_HOME=str(workdir / "lerobot_home"),
        TOKENIZERS_PARALLELISM="false",
        OMP_NUM_THREADS="1",
    )


def harness_module() -> Any:
    """The anchor harness imported by path (it imports no torch at module level)."""
    import importlib.util

    name = "vlash_bench_lerobot_anchor"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, HARNESS)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def build_anchor(workdir: Path, image_size: int) -> Path:
    """The harness's tiny SmolVLA for one camera size, built by its own ``_build`` (with the
    harness venv when there is one) into the dir its ``run --workdir`` reuses; the
    pretrained dir (``.../policy``) both servers load."""
    mdir = workdir / f"model_h{CHUNK}_std20_seed0"
    if not (mdir / "build.json").exists():
        py = HARNESS_PYTHON if HARNESS_PYTHON.exists() else Path(sys.executable)
        cmd = [str(py), str(HARNESS), "_build", "--model-dir", str(mdir), "--chunk-size",
               str(CHUNK), "--image-size", str(image_size), "--task", TASK]  # fmt: skip
        mdir.mkdir(parents=True, exist_ok=True)
        with open(mdir / "build.log", "w") as log:
            p = subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, env=harness_env(workdir),
                preexec_fn=kill_with_parent,
            )  # fmt: skip
            try:
                p.wait(600)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(5)
        if not (mdir / "build.json").exists():
            raise RuntimeError(f"the anchor model build failed: see {mdir / 'build.log'}")
    return mdir / "policy"


def _pct(xs: list[float], p: float) -> float | None:
    return float(np.percentile(xs, p)) if xs else None


def build_checkpoint(directory: Path) -> Path:
    """The tiny small_vla of the deploy tests (2 joints, any camera size)."""
    import torch

    from vlash.core.action_space import ActionSpace
    from vlash.policies import pretrained
    from vlash.policies import small_vla as sv

    torch.manual_seed(0)
    cfg = sv.SmallVLAConfig(
        state_dim=2, action_dim=2, horizon=10, num_cameras=1, image_size=32, patch_size=8,
        max_text_len=8, width=32, depth=2, heads=2, num_steps=4,
    )  # fmt: skip
    stats = {
        "observation.state": {"mean": np.zeros(2), "std": np.ones(2)},
        "action": {"mean": np.zeros(2), "std": np.full(2, 0.05)},
    }
    policy = sv.SmallVLAPolicy(
        sv.SmallVLA(cfg), sv.Normalizer.from_stats(stats), ActionSpace.absolute(2)
    )
    meta = pretrained.PolicyMeta("small_vla", 10, ActionSpace.absolute(2), (0, 1, 2, 3, 4))
    return pretrained.save(policy, directory, meta)


# ---- the server process -----------------------------------------------------------------


@dataclass(frozen=True)
class ServeProcConfig:
    """Hidden `_serve`: one checkpoint served by vlash's PolicyServer, for the benchmark."""

    ckpt: str  # the checkpoint directory (vlash or LeRobot)
    port: int = 0  # 0: any free port (printed as `PORT P`)
    model_ms: float = 0.0  # pad every chunk to this many ms when > 0


@dataclass(frozen=True)
class OpenpiServeProcConfig:
    """Hidden `_serve_openpi`: one checkpoint behind openpi's WebsocketPolicyServer."""

    ckpt: str  # the checkpoint directory (vlash or LeRobot)
    port: int  # the port to listen on
    model_ms: float = 0.0  # pad every chunk to this many ms when > 0


def serve_main(argv: list[str]) -> int:
    """Hidden: ``_serve --ckpt DIR --port P --model_ms M``: the checkpoint (vlash or LeRobot,
    loaded as `vlash serve` loads it: `vlash.policies.serving`) served, padded to M ms per chunk when M > 0."""
    a = parse(ServeProcConfig, argv, prog="vlash bench serve _serve")
    import torch

    from vlash.policies import serving
    from vlash.policies.padded import PaddedLatency
    from vlash.runtime.interfaces import ChunkPolicy
    from vlash.runtime.server import PolicyServer

    torch.set_num_threads(1)
    policy: ChunkPolicy
    policy, meta = serving.load(a.ckpt, num_threads=1)
    if a.model_ms > 0:
        policy = PaddedLatency(policy, a.model_ms / 1e3)
    server = PolicyServer(policy, meta, port=a.port).start()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"PORT {server.port}", flush=True)
    deadline = time.monotonic() + 900  # never outlives a forgotten parent for long
    while not stop.wait(0.2) and time.monotonic() < deadline:
        if os.getppid() == 1:
            break
    server.stop()
    print(json.dumps({"stats": server.stats.__dict__}), flush=True)
    return 0


def openpi_serve_main(argv: list[str]) -> int:
    """Hidden: ``_serve_openpi --ckpt DIR --port P --model_ms M``: the same checkpoint behind
    openpi's own `WebsocketPolicyServer` (PyPI's openpi-server, its code unchanged), so the
    robot side talks to a stock openpi server; the policy adapter maps openpi's unbatched
    keys to the model's and back, and is timed by openpi's server (``infer_ms``)."""
    a = parse(OpenpiServeProcConfig, argv, prog="vlash bench serve _serve_openpi")
    import torch
    from openpi_client import base_policy
    from openpi_server.websocket_policy_server import (
        WebsocketPolicyServer,
    )

    from vlash.policies import serving
    from vlash.policies.padded import PaddedLatency
    from vlash.runtime.interfaces import ChunkPolicy
    from vlash.runtime.server import input_keys

    torch.set_num_threads(1)
    policy: ChunkPolicy
    policy, meta = serving.load(a.ckpt, num_threads=1)
    if a.model_ms > 0:
        policy = PaddedLatency(policy, a.model_ms / 1e3)
    keys = input_keys(meta)  # openpi names -> the model's, batched, as vlash serve maps them

    class Adapter(base_policy.BasePolicy):
        def infer(self, obs: dict[str, Any]) -> dict[str, Any]:
            return {"actions": np.asarray(policy.infer(wire.from_openpi(obs, {}, keys)))[0]}

    server = WebsocketPolicyServer(Adapter(), host="127.0.0.1", port=a.port, metadata={})
    print(f"PORT {a.port}", flush=True)
    server.serve_forever()
    return 0


def openpi_pythonpath() -> str | None:
    """A folder holding only openpi's two packages from .venv-openpi (scripts/openpi_env.sh),
    for vlash's own interpreter: the openpi venv's numpy < 2 must not shadow this one's."""
    root = Path(__file__).resolve().parents[3]
    site = sorted((root / ".venv-openpi" / "lib").glob("python*/site-packages"))
    if not site or not (site[0] / "openpi_server").exists():
        return None
    folder = Path(tempfile.mkdtemp(prefix="vlash_openpi_pkgs_"))
    for name in ("openpi_client", "openpi_server"):
        (folder / name).symlink_to(site[0] / name)
    return str(folder)


class ServerProc:
    def __init__(
        self,
        ckpt: Path,
        model_ms: float,
        port: int = 0,
        env: dict[str, str] | None = None,
        kind: str = "_serve",
    ):
        self.ckpt, self.model_ms, self.env = ckpt, model_ms, env
        if kind == "_serve_openpi" and port == 0:
            port = _free_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vlash.bench.serve", kind, "--ckpt", str(ckpt),
             "--port", str(port), "--model_ms", str(model_ms)],
            stdout=subprocess.PIPE, text=True, env=env or dict(os.environ, OMP_NUM_THREADS="1"),
            preexec_fn=kill_with_parent,  # a killed benchmark leaves no server running
        )  # fmt: skip
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        while line and not line.startswith("PORT "):  # LeRobot's loading prints to stdout
            line = self.proc.stdout.readline()
        if not line.startswith("PORT "):
            self.stop()
            raise RuntimeError(f"the vlash server did not start: {line!r}")
        self.port = int(line.split()[1])
        if kind == "_serve_openpi":  # openpi's server prints before it listens
            _wait_listening(self.port, 60)

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_listening(port: int, timeout_s: float) -> None:
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"nothing listens on port {port} after {timeout_s:g} s")


# ---- vlash: the engine on the simulated robot ---------------------------------------------


def sim_robot(image_size: int, anchor: bool) -> Any:
    """The harness's simulated 6-joint arm (one random ``front`` camera), as LeRobot's
    RobotClient drives it; without the harness, vlash_sim's two-joint arm."""
    if anchor:
        harness = harness_module()
        cfg_cls = getattr(harness, "AnchorSimArmConfig", None) or harness._define_sim_robot()
        return harness.AnchorSimArm(cfg_cls(image_size=image_size, seed=0))
    from vlash.sim.config_lerobot_robot import VlashSimRobotConfig
    from vlash.sim.lerobot_robot import VlashSimRobot

    return VlashSimRobot(
        VlashSimRobotConfig(
            image_size=image_size, fps=FPS, calibration_dir=Path(tempfile.mkdtemp())
        )
    )


def run_vlash(
    port: int,
    duration_s: float,
    kill: ServerProc | None = None,
    *,
    image_size: int = 224,
    anchor: bool = False,
    openpi: bool = False,
) -> dict[str, Any]:
    """The engine at 50 Hz on the simulated arm (one camera) with a RemoteWorker (to a stock
    openpi server with `openpi`: unbatched observations, its horizon given, absolute joint
    targets)."""
    from vlash.runtime.adapters import LeRobotRobot
    from vlash.runtime.clock import WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.remote import RemoteWorker

    worker = RemoteWorker(
        f"127.0.0.1:{port}",
        backoff_s=(0.05, 0.5),
        reconnect_timeout_s=30,
        horizon=CHUNK if openpi else None,
    )
    sim = sim_robot(image_size, anchor)
    task = TASK if anchor else "reach the red target"
    if openpi:
        names = [k for k, v in sim.observation_features.items() if v is float]
        worker.use_action_space(LeRobotRobot.default_action_space(names, list(sim.action_features)))
    robot = LeRobotRobot(sim, task=task, action_space=worker.spec.action_space)
    offsets = worker.metadata.get("trained_offsets")
    cfg = EngineConfig(
        mode="vlash", execution_horizon=EXECUTION_HORIZON, latency_window=16, latency_percentile=90,
        latency_warmup=1, initial_delay_steps=4, inference_retries=3,
        trained_offsets=tuple(offsets) if isinstance(offsets, list) else None,
    )  # fmt: skip
    engine = Engine(robot, worker, cfg, WallClock(FPS))
    restarted: list[ServerProc] = []
    restart_s: list[float] = []
    restart_error: list[str] = []
    run_over = threading.Event()
    outage_thread: threading.Thread | None = None
    if kill is not None:

        def outage() -> None:
            time.sleep(duration_s / 4)
            kill.kill9()
            t_kill = time.perf_counter()
            try:
                restarted.append(ServerProc(kill.ckpt, kill.model_ms, port, env=kill.env))
                restart_s.append(time.perf_counter() - t_kill)
            except Exception as e:  # recorded: a restart that failed is a result too
                restart_error.append(f"{type(e).__name__}: {e}")
            # the restarted server dies with this thread (PR_SET_PDEATHSIG follows the
            # thread that started it): live until the run is over
            run_over.wait()

        outage_thread = threading.Thread(target=outage, daemon=True)
        outage_thread.start()
    try:
        tl = engine.run(int(duration_s * FPS))
    finally:
        if sim.is_connected:
            sim.disconnect()
        run_over.set()
        if outage_thread is not None:
            outage_thread.join(120)  # the restarted server is stopped below, by its pid
    rtt = worker.round_trips_s
    recs = [r for r in tl.inferences if r.status == "ok" and r.stages]
    # per request: round trip minus the server's policy call (preprocessor + model +
    # postprocessor, + padding for the small_vla stand-in); and minus the model alone
    call = ("preprocess", "inference", "postprocess", "padding")
    over = [r.stages["round_trip"] - sum(r.stages.get(k, 0.0) for k in call) for r in recs]
    over_model = [
        r.stages["round_trip"] - r.stages.get("inference", 0.0) - r.stages.get("padding", 0.0)
        for r in recs
    ]
    policy_s = [sum(r.stages.get(k, 0.0) for k in call) for r in recs]
    ids = np.asarray(tl.chunk_ids)
    first = int(np.argmax(ids >= 0)) if (ids >= 0).any() else len(ids)
    periods = np.diff(np.asarray(tl.times_s))
    ok_ids = {r.request_id for r in tl.inferences if r.status == "ok"}
    out: dict[str, Any] = {
        "obs_to_action_p50_ms": 1e3 * (_pct(rtt, 50) or 0),
        "obs_to_action_p99_ms": 1e3 * (_pct(rtt, 99) or 0),
        "overhead_p50_ms": 1e3 * (_pct(over, 50) or 0),
        "overhead_p99_ms": 1e3 * (_pct(over, 99) or 0),
        "overhead_vs_model_only_p50_ms": 1e3 * (_pct(over_model, 50) or 0),
        "policy_call_p50_ms": 1e3 * (_pct(policy_s, 50) or 0),
        "requests": len(recs),
        "ticks_executed_frac": float((ids[first:] >= 0).mean()) if first < len(ids) else 0.0,
        "jitter_p99_ms": 1e3 * float(np.percentile(np.abs(periods - 1 / FPS), 99)),
        "bytes_per_obs": worker.bytes_sent / max(1, worker.requests_sent),
        "stall_ticks_after_first": int((ids[first:] < 0).sum()),
        "reconnects": worker.reconnects,
        "stale_actions_executed": int(sum(1 for c in ids if c >= 0 and int(c) not in ok_ids)),
        "late_replies_discarded": worker.late_discarded,
        "round_trips_ms": [1e3 * float(v) for v in rtt],
    }
    for p in restarted:
        p.stop()
    out["_restarted"] = bool(restarted)
    if kill is not None:
        out["restart_s"] = restart_s[0] if restart_s else None
        out["restart_error"] = restart_error[0] if restart_error else None
    return out


# ---- LeRobot through the anchor harness ---------------------------------------------------


def run_lerobot(duration_s: float, workdir: Path, image_size: int) -> dict[str, Any]:
    """The harness's ``run`` on the model `build_anchor` put in `workdir` (same camera)."""
    if not HARNESS_PYTHON.exists():
        return lerobot_from_results(image_size)
    out_dir = workdir / "lerobot"
    cmd = [str(HARNESS_PYTHON), str(HARNESS), "run", "--fps", "50", "--duration", str(duration_s),
           "--chunk-size", str(CHUNK), "--image-size", str(image_size), "--task", TASK,
           "--workdir", str(workdir), "--out-dir", str(out_dir)]  # fmt: skip
    with open(workdir / "harness.log", "w") as log:
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, preexec_fn=kill_with_parent)
        try:
            p.wait(duration_s + 400)
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            p.wait(5)
    files = sorted(out_dir.glob("*.json"))
    if not files:
        return lerobot_from_results(image_size)
    res = json.loads(files[-1].read_text())
    out = summarize_lerobot(res, measured=True)
    out.update(lerobot_per_request(Path(res["run_dir"])))
    out.update(lerobot_bytes_per_obs(image_size))
    return out


def lerobot_per_request(run_dir: Path) -> dict[str, Any]:
    """Per request, from the harness's raw records: chunk received (after unpickling) minus
    the capture time of its observation (one host, one clock), minus the server's
    ``_predict_action_chunk`` for that observation (conversion, preprocessor, model,
    postprocessor), and minus its model call alone."""
    client = json.loads((run_dir / "client_records.json").read_text())
    server = [json.loads(x) for x in (run_dir / "server_records.jsonl").read_text().splitlines()]
    by_obs = {r["obs_ts"]: r for r in server if r.get("kind") == "chunk"}
    o2a, over, over_model, call = [], [], [], []
    for c in client.get("chunks", []):
        r = by_obs.get(c["obs_ts"])
        if c["obs_ts"] is None or r is None:
            continue
        lat = c["t_recv"] - c["obs_ts"]
        o2a.append(lat)
        over.append(lat - r["predict_s"])
        over_model.append(lat - r["model_s"])
        call.append(r["predict_s"])
    return {
        "obs_to_action_p50_ms": 1e3 * (_pct(o2a, 50) or 0),
        "obs_to_action_p99_ms": 1e3 * (_pct(o2a, 99) or 0),
        "overhead_p50_ms": 1e3 * (_pct(over, 50) or 0),
        "overhead_p99_ms": 1e3 * (_pct(over, 99) or 0),
        "overhead_vs_model_only_p50_ms": 1e3 * (_pct(over_model, 50) or 0),
        "policy_call_p50_ms": 1e3 * (_pct(call, 50) or 0),
        "requests": len(over),
        "overhead_source": f"per request, from the raw records in {run_dir}",
    }


BYTES_SCRIPT = """
import pickle, sys, time, numpy as np
from lerobot.async_inference.helpers import TimedObservation
from lerobot.transport import services_pb2
from lerobot.transport.utils import send_bytes_in_chunks
s = int(sys.argv[1]); rng = np.random.default_rng(0)
joints = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
raw = {f"{j}.pos": float(v) for j, v in zip(joints, rng.uniform(-50, 50, 6))}
raw["front"] = rng.integers(0, 256, size=(s, s, 3), dtype=np.uint8)
raw["task"] = sys.argv[2]
obs = TimedObservation(timestamp=time.time(), observation=raw, timestep=123, must_go=True)
data = pickle.dumps(obs)
msgs = list(send_bytes_in_chunks(data, services_pb2.Observation))
print(len(data), sum(m.ByteSize() for m in msgs))
"""


def lerobot_bytes_per_obs(image_size: int) -> dict[str, Any]:
    """What RobotClient.send_observation sends for one observation of the harness's arm:
    ``pickle.dumps(TimedObservation)`` of the same raw dict, cut into LeRobot's protobuf
    ``Observation`` messages (their serialized size; gRPC/HTTP2 framing not counted)."""
    try:
        out = subprocess.run(
            [str(HARNESS_PYTHON), "-c", BYTES_SCRIPT, str(image_size), TASK],
            capture_output=True, text=True, timeout=120, env=harness_env(Path(tempfile.mkdtemp())),
        )  # fmt: skip
        pickled, proto = (int(x) for x in out.stdout.split()[-2:])
    except (OSError, ValueError, subprocess.TimeoutExpired):
        return {}
    return {
        "bytes_per_obs": proto,
        "bytes_per_obs_pickle": pickled,
        "bytes_per_obs_source": "pickle.dumps(TimedObservation) of the harness arm's raw "
        "observation, in LeRobot's protobuf Observation chunks (measured in the harness venv)",
    }


def summarize_lerobot(res: dict[str, Any], *, measured: bool) -> dict[str, Any]:
    s = res["summary"]
    o2a, model = s["obs_to_action_ms"], s["model_ms"]
    size = int(res["config"].get("image_size", 64))
    return {
        "obs_to_action_p50_ms": o2a["p50"],
        "obs_to_action_p99_ms": o2a["p99"],
        "overhead_p50_ms": o2a["p50"] - s["inference_ms"]["p50"],
        "overhead_p99_ms": o2a["p99"] - s["inference_ms"]["p50"],
        "overhead_vs_model_only_p50_ms": o2a["p50"] - model["p50"],
        "ticks_executed_frac": 1.0 - s["steady_stall_fraction"],
        "jitter_p99_ms": s["jitter_ms"]["p99"],
        "bytes_per_obs": size * size * 3 + 6 * 8,
        "bytes_per_obs_source": f"estimate: the raw {size}x{size} frame + 6 float64 joints "
        "(a lower bound: LeRobot pickles the dict)",
        "overhead_source": "from the summary: obs->action percentile minus the median server "
        "inference time",
        "model_ms_p50": model["p50"],
        "camera": f"{size}x{size}",
        "measured_in_this_run": measured,
        "loadavg_before": res.get("host", {}).get("loadavg_before"),
    }


def lerobot_from_results(image_size: int = 64) -> dict[str, Any]:
    """The anchor's own results (64x64 camera): NOT measured in this run."""
    files = sorted((HARNESS.parent / "results").glob("lerobot_async_50fps_*.json"))
    if not files:
        return {"measured_in_this_run": False, "notes": "no LeRobot venv and no anchor results"}
    out = summarize_lerobot(json.loads(files[0].read_text()), measured=False)
    out["notes"] = (
        f"NOT measured in this run (no harness venv at {HARNESS_PYTHON}): from {files[0]}, "
        f"its camera {out['camera']} (this run's vlash camera: {image_size}x{image_size})"
    )
    return out


# ---- load and faults ----------------------------------------------------------------------


def obs_for(metadata: dict[str, Any], seed: int) -> dict[str, Any]:
    """A random observation of the served policy's features (its state dim and cameras;
    one 224x224 ``top`` camera for a policy that does not name them)."""
    from vlash.policies.features import policy_features

    ft = policy_features(dict(metadata.get("config") or {}))
    cams = {k: v or (3, 224, 224) for k, v in (ft.cameras or {}).items()}
    rng = np.random.default_rng(seed)
    obs: dict[str, Any] = {
        "observation.state": rng.normal(size=(1, ft.state_dim)).astype(np.float32),
        "task": [TASK if ft.cameras else "reach the red target"],
    }
    for key, (_, h, w) in (cams or {"observation.images.top": (3, 224, 224)}).items():
        obs[key] = rng.integers(0, 255, (1, h, w, 3), dtype=np.uint8)
    return obs


def load_test(port: int, clients: int, requests: int) -> dict[str, Any]:
    from vlash.runtime.interfaces import InferenceRequest
    from vlash.runtime.remote import RemoteWorker

    rtts: list[float] = []
    errors = [0]
    lock = threading.Lock()

    def client(i: int) -> None:
        try:
            w = RemoteWorker(f"127.0.0.1:{port}", reconnect_timeout_s=1)
        except Exception:  # refused: every request of this client counts as an error
            with lock:
                errors[0] += requests
            return
        try:
            for k in range(requests):
                w.submit(InferenceRequest(k, k, obs_for(w.metadata, i * 1000 + k)))
                deadline = time.perf_counter() + 30
                res = None
                while res is None and time.perf_counter() < deadline:
                    got = w.poll(0)
                    res = got[0] if got else None
                    time.sleep(0.0005)
                with lock:
                    if res is None or res.error is not None:
                        errors[0] += 1
                    else:
                        rtts.append(res.stages["round_trip"])
        finally:
            w.close()

    ts = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(clients)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(120)
    return {"clients": clients, "p99_ms": 1e3 * (_pct(rtts, 99) or 0), "errors": errors[0]}


def _round_trips(worker: Any, seconds: float, seed: int) -> tuple[list[float], int]:
    """Requests back to back on `worker` for `seconds`: (round trips, errors)."""
    from vlash.runtime.interfaces import InferenceRequest

    rtts: list[float] = []
    errors, k = 0, 0
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline:
        worker.submit(InferenceRequest(k, k, obs_for(worker.metadata, seed + k)))
        res, until = None, time.perf_counter() + 30
        while res is None and time.perf_counter() < until:
            got = worker.poll(0)
            res = got[0] if got else None
            time.sleep(0.0005)
        if res is None or res.error is not None:
            errors += 1
        else:
            rtts.append(res.stages["round_trip"])
        k += 1
    return rtts, errors


def attack(port: int, seconds: float, slow: int = 200, hold_s: float = 7.0) -> dict[str, Any]:
    """A robot's client, connected before the attack, measured alone, then while `slow`
    peers open connections and send one byte a second (slowloris: an HTTP upgrade never
    finished), for longer than the server's 5 s handshake deadline; how many of the slow
    connections the server cut or refused."""
    import socket

    from vlash.runtime.remote import RemoteWorker

    good = RemoteWorker(f"127.0.0.1:{port}", reconnect_timeout_s=5)
    stop = threading.Event()
    socks: list[socket.socket] = []
    cut = [0]
    try:
        alone, err_alone = _round_trips(good, seconds, 0)

        def drip() -> None:
            while not stop.wait(1.0):
                for s in list(socks):
                    try:
                        s.send(b"X")
                    except OSError:
                        socks.remove(s)
                        cut[0] += 1
                        s.close()

        for _ in range(slow):
            try:
                s = socket.create_connection(("127.0.0.1", port), timeout=2)
                s.send(b"GET / HTTP/1.1\r\nHost: x\r\n")
                socks.append(s)
            except OSError:
                cut[0] += 1  # refused at once
        dripper = threading.Thread(target=drip, daemon=True)
        dripper.start()
        loaded, err_loaded = _round_trips(good, max(seconds, hold_s), 10_000)
    finally:
        stop.set()
        for s in socks:
            s.close()
        good.close()
    p_alone, p_loaded = _pct(alone, 99) or 0.0, _pct(loaded, 99) or 0.0
    return {
        "slow_connections": slow,
        "good_client_requests": [len(alone), len(loaded)],
        "good_client_p99_ms_alone": 1e3 * p_alone,
        "good_client_p99_ms_under_attack": 1e3 * p_loaded,
        "good_client_p99_ratio": p_loaded / p_alone if p_alone > 0 and loaded else None,
        "good_client_errors": err_alone + err_loaded,
        "slow_cut_by_server": cut[0],
    }


def malformed_messages(port: int, n: int) -> tuple[int, int]:
    """n bad messages of several kinds on one vlash session; (sent, error replies received:
    each must get one, and the session must go on)."""
    import msgpack
    from websockets.sync.client import connect

    ext = {"request_id": 1, "tick": 0, "rtc": None}

    def arr(dtype: str, shape: list[int], data: bytes) -> dict[bytes, Any]:
        return {b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": shape}

    kinds: list[bytes | str] = [
        b"\xc1 not msgpack",  # a reserved msgpack byte
        "a text frame",
        msgpack.packb({"observation.state": arr("|O", [1, 2], b"\0" * 16), "vlash": ext}),
        msgpack.packb({"observation.state": arr("<f4", [1, 9], b"\0" * 8), "vlash": ext}),
        msgpack.packb({"observation.state": arr(">f4", [1, 2], b"\0" * 8), "vlash": ext}),
        msgpack.packb({"observation.state": arr("<f4", [0, 2**62, 2**62], b""), "vlash": ext}),
        msgpack.packb({"observation.state": 1, "vlash": {"request_id": True}}),
        msgpack.packb([1, 2, 3]),
    ]
    sent = replies = 0
    with connect(f"ws://127.0.0.1:{port}", additional_headers={"X-Vlash-Protocol": "2"}) as ws:
        ws.recv(timeout=10)  # the metadata
        for i in range(n):
            try:
                ws.send(kinds[i % len(kinds)])
                sent += 1
                data = ws.recv(timeout=10)
                reply = wire.unpackb(data) if isinstance(data, bytes) else None
                replies += isinstance(reply, dict) and bool(reply.get("vlash", {}).get("error"))
            except Exception:
                break
    return sent, replies


# ---- main ---------------------------------------------------------------------------------


def host_load() -> dict[str, Any]:
    """`uptime` and the load average (the machine is shared: read the numbers with it)."""
    try:
        up = subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        up = ""
    return {"uptime": up, "loadavg": list(os.getloadavg()), "nproc": os.cpu_count()}


def served_model(
    workdir: Path, size: int, model_ms: float
) -> tuple[bool, Path, dict[str, str] | None, float]:
    """What the vlash side serves: (anchor usable, checkpoint, server env, pad ms): the
    anchor harness's SmolVLA at `size` px when its venv is usable, else a tiny small_vla
    padded to `model_ms`."""
    if anchor_usable():
        return True, build_anchor(workdir, size), harness_env(workdir), 0.0
    return False, build_checkpoint(workdir / "ckpt"), None, model_ms


def side_by_side(
    work: Path, size: int, duration: float, *, lerobot: bool, model_ms: float
) -> dict[str, Any]:
    """vlash then LeRobot on the same checkpoint, camera and arm (one after the other, so
    they do not compete for the two cores)."""
    wd = work / f"img{size}"
    anchor, ckpt, env, pad = served_model(wd, size, model_ms)
    srv = ServerProc(ckpt, pad, env=env)
    try:
        load_before = host_load()
        v = run_vlash(srv.port, duration, image_size=size, anchor=anchor)
        v.pop("_restarted")
    finally:
        srv.stop()
    v["camera"] = f"{size}x{size}"
    v["bytes_per_obs_source"] = "RemoteWorker: bytes sent per request (header + raw uint8 frame)"
    v["host_before"] = load_before
    if not anchor:
        v["notes"] = (
            f"no usable harness at {HARNESS} (it needs its venv, {HARNESS_PYTHON}, or grpcio "
            f"here): a tiny small_vla padded to {model_ms} ms"
        )
    lr = run_lerobot(duration, wd, size) if lerobot and anchor else lerobot_from_results(size)
    lr["host_after"] = host_load()
    model = (
        f"the anchor harness's tiny random SmolVLA ({ckpt}), 6-D state/action, chunk {CHUNK}, "
        "one torch thread, served to both"
        if anchor
        else "vlash: tiny small_vla padded to model_ms; LeRobot: the anchor's results"
    )
    return {"vlash": v, "lerobot": lr, "model": model, "checkpoint": str(ckpt)}


def record_trace(path: Path, duration: float, model_ms: float) -> int:
    """`--trace`: one vlash remote run; its round trips, in request order, to `path`."""
    work = Path(tempfile.mkdtemp(prefix="vlash_bench_trace_"))
    anchor, ckpt, env, pad = served_model(work, 224, model_ms)
    srv = ServerProc(ckpt, pad, env=env)
    try:
        run = run_vlash(srv.port, duration, image_size=224, anchor=anchor)
    finally:
        srv.stop()
    rtt = run["round_trips_ms"]
    write_json(
        path,
        {
            "round_trips_ms": rtt,
            "period_ms": 1e3 / FPS,
            "model": "the anchor harness's tiny random SmolVLA, one torch thread"
            if anchor
            else f"a tiny small_vla padded to {model_ms} ms",
            "camera": "224x224",
            "duration_s": duration,
            "machine": machine(),
            "host": host_load(),
        },
    )
    q = np.percentile(rtt, [50, 90, 99]) if rtt else [float("nan")] * 3
    print(f"{len(rtt)} round trips, p50 {q[0]:.1f} / p90 {q[1]:.1f} / p99 {q[2]:.1f} ms -> {path}")
    return 0


def run_openpi(
    ckpt: Path, model_ms: float, env: dict[str, str] | None, duration: float
) -> dict[str, Any]:
    """vlash's engine through the openpi protocol to openpi's own server (same checkpoint,
    same arm); skipped, with the reason, without .venv-openpi (scripts/openpi_env.sh)."""
    path = openpi_pythonpath()
    if path is None:
        return {"skipped": "no .venv-openpi with openpi-server: run scripts/openpi_env.sh"}
    base = env or dict(os.environ, OMP_NUM_THREADS="1")
    srv = ServerProc(
        ckpt,
        model_ms,
        env={**base, "PYTHONPATH": os.pathsep.join([path, base.get("PYTHONPATH", "")])},
        kind="_serve_openpi",
    )
    try:
        r = run_vlash(srv.port, duration, image_size=224, anchor=env is not None, openpi=True)
        r.pop("_restarted")
    finally:
        srv.stop()
    r["camera"] = "224x224"
    r["server"] = "openpi-server 0.1.0's WebsocketPolicyServer (unchanged), the same checkpoint"
    r["overhead_source"] = (
        "round trip minus the server's infer_ms (openpi's timing of the policy call)"
    )
    return r


def targets(out: dict[str, Any]) -> dict[str, Any]:
    v, lr, f = out["vlash"], out["lerobot"], out["faults"]
    ratio = (
        v["overhead_p50_ms"] / lr["overhead_p50_ms"]
        if lr.get("overhead_p50_ms") and lr["overhead_p50_ms"] > 0
        else None
    )
    return {
        "overhead_p50_le_5ms_224": v["overhead_p50_ms"] <= 5.0 and v["camera"] == "224x224",
        "ticks_executed_100pct": v["ticks_executed_frac"] >= 1.0,
        "overhead_ratio_vs_lerobot": ratio,
        "overhead_le_half_lerobot_same_run": ratio is not None
        and ratio <= 0.5
        and bool(lr.get("measured_in_this_run")),
        "no_crashes_no_stale": f["server_crashes"] == 0 and f["stale_actions_executed"] == 0,
        "attack_good_client_p99_le_2x": (out.get("attack") or {}).get("good_client_p99_ratio")
        is not None
        and out["attack"]["good_client_p99_ratio"] <= 2.0,
        "jitter_p99_le_lerobot_same_run": bool(lr.get("measured_in_this_run"))
        and v["jitter_p99_ms"] <= lr.get("jitter_p99_ms", 0.0),
        "ticks_executed_999": v["ticks_executed_frac"] >= 0.999,
    }


STACK_COLORS = {"vlash": "tab:blue", "lerobot": "tab:orange", "openpi": "tab:green"}


def plot(payload: dict[str, Any], path: str | Path) -> Path:
    """A PNG from the JSON alone, per camera size and stack: the overhead (p50 solid, p99
    light), the share of ticks executed, and the control loop's jitter p99."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_camera = {
        c: dict(r)
        for c, r in (
            payload.get("by_camera")
            or {
                payload["vlash"].get("camera", "?"): {
                    "vlash": payload["vlash"],
                    "lerobot": payload["lerobot"],
                }
            }
        ).items()
    }
    openpi = payload.get("openpi") or {}
    if openpi.get("camera") in by_camera and "skipped" not in openpi:
        by_camera[openpi["camera"]]["openpi"] = openpi
    cameras = list(by_camera)
    stacks = [s for s in STACK_COLORS if any(s in by_camera[c] for c in cameras)]
    names = {"vlash": "vlash serve", "lerobot": "LeRobot gRPC", "openpi": "openpi's server"}
    fig, axes = plt.subplots(1, 3, figsize=(12.5, 3.8))
    width = 0.8 / max(len(stacks), 1)
    x = np.arange(len(cameras))

    def value(cam: str, stack: str, key: str) -> float | None:
        v = by_camera[cam].get(stack, {}).get(key)
        return None if v is None else float(v)

    def label(ax: Any, xi: float, y: float, text: str) -> None:
        ax.annotate(text, (xi, y), ha="center", va="bottom", fontsize=7, xytext=(0, 1),
                    textcoords="offset points")  # fmt: skip

    for j, stack in enumerate(stacks):
        xs = x + (j - (len(stacks) - 1) / 2) * width
        color = STACK_COLORS[stack]
        measured = all(
            by_camera[c].get(stack, {}).get("measured_in_this_run", True) for c in cameras
        )
        name = names[stack] + ("" if measured else " (not measured)")
        for xi, cam in zip(xs, cameras, strict=True):
            p50, p99 = value(cam, stack, "overhead_p50_ms"), value(cam, stack, "overhead_p99_ms")
            if p99 is not None:
                axes[0].bar(xi, p99, width, color=color, alpha=0.35)
            if p50 is not None:
                axes[0].bar(
                    xi, p50, width * 0.6, color=color, label=name if cam == cameras[0] else None
                )
            if p50 is not None and p99 is not None:  # one label: the bars may be close
                label(axes[0], xi, p99, f"{p50:.1f}\n/{p99:.1f}")
            frac = value(cam, stack, "ticks_executed_frac")
            if frac is not None:
                axes[1].bar(
                    xi, 100 * frac, width, color=color, label=name if cam == cameras[0] else None
                )
                label(axes[1], xi, 100 * frac, f"{100 * frac:.1f} %")
            jit = value(cam, stack, "jitter_p99_ms")
            if jit is not None:
                axes[2].bar(xi, jit, width, color=color, label=name if cam == cameras[0] else None)
                label(axes[2], xi, jit, f"{jit:.1f}")
    titles = (
        "overhead per request, p50 / p99 (ms):\nobs->action minus the server's policy call",
        "ticks executed (%)",
        "control-loop jitter p99 (ms)",
    )
    for ax, title in zip(axes, titles, strict=True):
        ax.set_title(title, fontsize=9)
        ax.set_xticks(x, [f"camera {c}" for c in cameras])
        ax.margins(y=0.15)
        ax.grid(axis="y", alpha=0.3)
    fracs = [
        v for c in cameras for s in stacks if (v := value(c, s, "ticks_executed_frac")) is not None
    ]
    if fracs:
        low = float(np.floor(max(0.0, 100 * min(fracs) - 3)))
        axes[1].set_ylim(low, 100.6)
        axes[1].set_title(f"ticks executed (%; the axis starts at {low:.0f} %)", fontsize=9)
    axes[0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3)
    cfg = payload.get("config", {})
    fig.suptitle(
        f"Remote inference on loopback (same model, same arm), {cfg.get('fps', FPS):g} Hz, "
        f"chunk {cfg.get('chunk_size', CHUNK)}, {cfg.get('duration_s', 0):g} s per side",
        fontsize=11,
    )
    fig.tight_layout()
    from vlash.runtime.plot import save_figure

    return save_figure(fig, path)


@dataclass(frozen=True)
class ServeBenchConfig:
    """`vlash bench serve`: remote inference on loopback, vlash's beside LeRobot's gRPC stack."""

    quick: bool = False  # 8 s runs, the 224 px camera only, shorter load/attack/kill runs
    json: str | None = None  # write results here (and a PNG beside it)
    plot_only: str | None = None  # redraw JSON's PNG (beside it) from it and run nothing
    model_ms: float = 55.0  # the small_vla stand-in's pad
    no_lerobot: bool = False  # report LeRobot's anchor results
    # run only vlash's remote run (224 px, the anchor's SmolVLA where usable) and write its
    # per-request observation-to-action times here: a latency trace for `vlash bench delays
    # --latency-models trace` (vlash.sim.latency)
    trace: str | None = None
    duration: float | None = None  # seconds per run


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "_serve":
        return serve_main(argv[1:])
    if argv and argv[0] == "_serve_openpi":
        return openpi_serve_main(argv[1:])
    a = parse(ServeBenchConfig, argv, prog="vlash bench serve")
    if a.trace:
        return record_trace(Path(a.trace), a.duration or 30.0, a.model_ms)
    if a.plot_only:
        print(
            plot(json.loads(Path(a.plot_only).read_text()), Path(a.plot_only).with_suffix(".png"))
        )
        return 0
    duration = a.duration or (8.0 if a.quick else 20.0)
    sizes = (224,) if a.quick else (224, 64)
    work = Path(tempfile.mkdtemp(prefix="vlash_bench_serve_"))
    out: dict[str, Any] = {"host_start": host_load()}
    by_camera = {
        f"{s}x{s}": side_by_side(work, s, duration, lerobot=not a.no_lerobot, model_ms=a.model_ms)
        for s in sizes
    }
    main_run = by_camera["224x224"]
    out["vlash"], out["lerobot"] = main_run["vlash"], main_run["lerobot"]
    out["by_camera"] = {
        k: {"vlash": r["vlash"], "lerobot": r["lerobot"]} for k, r in by_camera.items()
    }
    env = harness_env(work / "img224") if anchor_usable() else None
    pad = 0.0 if env else a.model_ms
    out["openpi"] = run_openpi(Path(main_run["checkpoint"]), pad, env, duration)
    srv = ServerProc(Path(main_run["checkpoint"]), pad, env=env)
    try:
        out["load"] = [load_test(srv.port, c, 3 if a.quick else 10) for c in (1, 4, 16)]
        out["attack"] = attack(srv.port, 3.0 if a.quick else 8.0)
        sent, replies = malformed_messages(srv.port, 1000)
        crashes = 0 if srv.alive() else 1
    finally:
        srv.stop()
    # the kill -9 run on the small_vla stand-in: it restarts in about a second
    ckpt = build_checkpoint(work / "ckpt_faults")
    srv = ServerProc(ckpt, a.model_ms)
    try:
        fault = run_vlash(srv.port, 12.0 if a.quick else 16.0, kill=srv)
    finally:
        srv.stop()
    out["faults"] = {
        "malformed_sent": sent,
        "error_replies": replies,
        "server_crashes": crashes,
        "stale_actions_executed": fault["stale_actions_executed"],
        "reconnects": fault["reconnects"],
        "kill9_stall_ticks": fault["stall_ticks_after_first"],
        "model": "malformed + load: the served SmolVLA; kill -9: a tiny small_vla padded to "
        f"{a.model_ms} ms on vlash_sim (restarts in ~1 s)",
    }
    out["targets"] = targets(out)
    out["host_end"] = host_load()
    out["config"] = {
        "fps": FPS,
        "duration_s": duration,
        "chunk_size": CHUNK,
        "execution_horizon": EXECUTION_HORIZON,
        "cameras": list(by_camera),
        "model": main_run["model"],
        "robot": "the harness's AnchorSimArm (6 joints, one random RGB camera 'front') on both "
        "sides"
        if anchor_usable()
        else "vlash_sim",
        "overhead": "per request: observation -> action minus the server's policy call for it "
        "(LeRobot's pre/postprocessors + model; LeRobot's also its raw->LeRobot conversion); "
        "overhead_vs_model_only_p50_ms subtracts only the model call",
        "harness": str(HARNESS),
        "harness_python": str(HARNESS_PYTHON) if HARNESS_PYTHON.exists() else None,
    }
    print(json.dumps(out, indent=2))
    if a.json:
        write_json(a.json, out)
        print(f"wrote {plot(out, Path(a.json).with_suffix('.png'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
