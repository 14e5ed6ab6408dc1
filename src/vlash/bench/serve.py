"""`vlash bench serve [--quick] [--json FILE]`: remote inference on loopback, vlash's
`vlash serve` + RemoteWorker beside LeRobot 0.6.1's PolicyServer + RobotClient.

vlash: a server process (a tiny small_vla padded to `--model_ms` per chunk, one torch
thread) and, in this process, the engine driving the simulated LeRobot robot (one 224x224
camera) at 50 Hz through a RemoteWorker. LeRobot: the anchor harness
(../shared/anchors/lerobot_async/harness.py, its own venv with lerobot[async]) run as a
subprocess in the same invocation; when its venv is missing, its RESULTS.md figures are
reported instead, marked ``"measured_in_this_run": false``. Then: 1, 4 and 16 clients on
one server (bounded request loops), malformed / oversized / unauthenticated messages, and a
server kill -9'd mid-run. Loopback only; every process started here is ended by its pid.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from vlash.runtime import wire

HARNESS = Path(
    os.environ.get("VLASH_LEROBOT_HARNESS", "/work/shared/anchors/lerobot_async/harness.py")
)
HARNESS_PYTHON = Path(
    os.environ.get("VLASH_LEROBOT_PYTHON", str(HARNESS.parent / ".venv/bin/python"))
)
FPS = 50.0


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


def serve_main(argv: list[str]) -> int:
    """Hidden: ``_serve --ckpt DIR --port P --model_ms M``: the padded policy served."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--model_ms", type=float, default=55.0)
    a = ap.parse_args(argv)
    import torch

    from vlash.policies import serving
    from vlash.policies.padded import PaddedLatency
    from vlash.runtime.server import PolicyServer

    torch.set_num_threads(1)
    policy, meta = serving.load(a.ckpt, num_threads=1)
    server = PolicyServer(PaddedLatency(policy, a.model_ms / 1e3), meta, port=a.port).start()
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


class ServerProc:
    def __init__(self, ckpt: Path, model_ms: float, port: int = 0):
        self.ckpt, self.model_ms = ckpt, model_ms
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vlash.bench.serve", "_serve", "--ckpt", str(ckpt),
             "--port", str(port), "--model_ms", str(model_ms)],
            stdout=subprocess.PIPE, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"),
        )  # fmt: skip
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line.startswith("PORT "):
            self.stop()
            raise RuntimeError(f"the vlash server did not start: {line!r}")
        self.port = int(line.split()[1])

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


# ---- vlash: the engine on the simulated robot ---------------------------------------------


def run_vlash(port: int, duration_s: float, kill: ServerProc | None = None) -> dict[str, Any]:
    """The engine at 50 Hz on vlash_sim (one 224x224 camera) with a RemoteWorker."""
    from vlash.runtime.adapters import LeRobotRobot
    from vlash.runtime.clock import WallClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.remote import RemoteWorker
    from vlash.sim.config_lerobot_robot import VlashSimRobotConfig
    from vlash.sim.lerobot_robot import VlashSimRobot

    worker = RemoteWorker("127.0.0.1", port, backoff_s=(0.05, 0.5), reconnect_timeout_s=30)
    sim = VlashSimRobot(
        VlashSimRobotConfig(image_size=224, fps=FPS, calibration_dir=Path(tempfile.mkdtemp()))
    )
    robot = LeRobotRobot(sim, task="reach the red target", action_space=worker.spec.action_space)
    cfg = EngineConfig(
        mode="vlash", execution_horizon=5, latency_window=16, latency_percentile=90,
        latency_warmup=1, initial_delay_steps=4, inference_retries=3,
        trained_offsets=(0, 1, 2, 3, 4),
    )  # fmt: skip
    engine = Engine(robot, worker, cfg, WallClock(FPS))
    restarted: list[ServerProc] = []
    if kill is not None:

        def outage() -> None:
            time.sleep(duration_s / 3)
            kill.kill9()
            restarted.append(ServerProc(kill.ckpt, kill.model_ms, port))

        threading.Thread(target=outage, daemon=True).start()
    try:
        tl = engine.run(int(duration_s * FPS))
    finally:
        if sim.is_connected:
            sim.disconnect()
    rtt = worker.round_trips_s
    recs = [r for r in tl.inferences if r.status == "ok" and r.stages]
    over = [
        r.stages["round_trip"]
        - sum(v for k, v in r.stages.items() if k in ("inference", "padding"))
        for r in recs
    ]
    ids = np.asarray(tl.chunk_ids)
    first = int(np.argmax(ids >= 0)) if (ids >= 0).any() else len(ids)
    periods = np.diff(np.asarray(tl.times_s))
    ok_ids = {r.request_id for r in tl.inferences if r.status == "ok"}
    out = {
        "obs_to_action_p50_ms": 1e3 * (_pct(rtt, 50) or 0),
        "obs_to_action_p99_ms": 1e3 * (_pct(rtt, 99) or 0),
        "overhead_p50_ms": 1e3 * (_pct(over, 50) or 0),
        "overhead_p99_ms": 1e3 * (_pct(over, 99) or 0),
        "ticks_executed_frac": float((ids[first:] >= 0).mean()) if first < len(ids) else 0.0,
        "jitter_p99_ms": 1e3 * float(np.percentile(np.abs(periods - 1 / FPS), 99)),
        "bytes_per_obs": worker.bytes_sent / max(1, worker.requests_sent),
        "stall_ticks_after_first": int((ids[first:] < 0).sum()),
        "reconnects": worker.reconnects,
        "stale_actions_executed": int(sum(1 for c in ids if c >= 0 and int(c) not in ok_ids)),
        "late_replies_discarded": worker.late_discarded,
    }
    for p in restarted:
        p.stop()
    out["_restarted"] = bool(restarted)
    return out


# ---- LeRobot through the anchor harness ---------------------------------------------------


def run_lerobot(duration_s: float, workdir: Path) -> dict[str, Any]:
    if not HARNESS_PYTHON.exists():
        return lerobot_from_results()
    out_dir = workdir / "lerobot"
    cmd = [str(HARNESS_PYTHON), str(HARNESS), "run", "--fps", "50", "--duration", str(duration_s),
           "--workdir", str(workdir / "harness"), "--out-dir", str(out_dir)]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        p.wait(duration_s + 400)
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGKILL)
        p.wait(5)
    files = sorted(out_dir.glob("*.json"))
    if not files:
        return lerobot_from_results()
    res = json.loads(files[-1].read_text())
    return summarize_lerobot(res, measured=True)


def summarize_lerobot(res: dict[str, Any], *, measured: bool) -> dict[str, Any]:
    s = res["summary"]
    o2a, model = s["obs_to_action_ms"], s["model_ms"]
    size = int(res["config"].get("image_size", 64))
    return {
        "obs_to_action_p50_ms": o2a["p50"],
        "obs_to_action_p99_ms": o2a["p99"],
        "overhead_p50_ms": o2a["p50"] - model["p50"],
        "overhead_p99_ms": o2a["p99"] - model["p50"],
        "ticks_executed_frac": 1.0 - s["steady_stall_fraction"],
        "jitter_p99_ms": s["jitter_ms"]["p99"],
        "bytes_per_obs": size * size * 3 + 6 * 4,
        "measured_in_this_run": measured,
        "notes": "overhead = obs->action minus the median model time; bytes_per_obs = the raw "
        f"{size}x{size} frame + 6 float state (a lower bound: LeRobot pickles it)",
    }


def lerobot_from_results() -> dict[str, Any]:
    files = sorted((HARNESS.parent / "results").glob("lerobot_async_50fps_*.json"))
    if not files:
        return {"measured_in_this_run": False, "notes": "no LeRobot venv and no anchor results"}
    out = summarize_lerobot(json.loads(files[0].read_text()), measured=False)
    out["notes"] = f"NOT measured in this run: from {files[0]}; " + out["notes"]
    return out


# ---- load and faults ----------------------------------------------------------------------


def obs224(seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {
        "observation.state": rng.normal(size=(1, 2)).astype(np.float32),
        "observation.images.top": rng.integers(0, 255, (1, 224, 224, 3), dtype=np.uint8),
        "task": ["reach the red target"],
    }


def load_test(port: int, clients: int, requests: int) -> dict[str, Any]:
    from vlash.runtime.interfaces import InferenceRequest
    from vlash.runtime.remote import RemoteWorker

    rtts: list[float] = []
    errors = [0]
    lock = threading.Lock()

    def client(i: int) -> None:
        try:
            w = RemoteWorker("127.0.0.1", port, reconnect_timeout_s=1)
        except OSError:
            with lock:
                errors[0] += requests
            return
        try:
            for k in range(requests):
                w.submit(InferenceRequest(k, k, obs224(i * 1000 + k)))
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


def malformed_messages(port: int, n: int) -> tuple[int, int]:
    """n bad messages of several kinds; (sent, error replies received)."""
    good = b"".join(bytes(p) for p in wire.encode({"type": "infer", "x": np.zeros(8, np.uint8)}))
    hello = b"".join(
        bytes(p) for p in wire.encode({"type": "hello", "protocol": wire.PROTOCOL_VERSION})
    )
    bad_hello = b"".join(bytes(p) for p in wire.encode({"type": "hello", "protocol": 99}))
    kinds: list[tuple[bool, bytes]] = [  # (after a valid hello, bytes)
        (False, b"GET / HTTP/1.1\r\n\r\n"),  # not our protocol
        (False, good),  # unauthenticated: a request before the hello
        (False, bad_hello),  # wrong protocol version
        (True, wire.MAGIC + (2**31).to_bytes(4, "big")),  # oversized
        (True, good.replace(b'"|u1"', b'"|O1"')),  # object dtype
        (True, good.replace(b'"shape":[8]', b'"shape":[9]')),  # shape vs bytes
        (True, good[:8] + b"\x00\x00\x00\x05{bad}" + good[17:]),  # not JSON
        (True, good),  # a frame that is not a request
    ]
    sent = replies = 0
    conn: socket.socket | None = None
    for i in range(n):
        after_hello, data = kinds[i % len(kinds)]
        try:
            if conn is None or not after_hello:
                if conn is not None:
                    conn.close()
                conn = socket.create_connection(("127.0.0.1", port), timeout=5)
                if after_hello:
                    conn.sendall(hello)
                    wire.recv(conn, 1 << 20)
            conn.sendall(data)
            sent += 1
            msg, _ = wire.recv(conn, 1 << 20)
            replies += msg.get("type") == "error"
        except (OSError, wire.ProtocolError):
            pass
        if not after_hello or b"\x80\x00\x00\x00" in data[4:8]:
            conn.close()  # type: ignore[union-attr]
            conn = None
    if conn is not None:
        conn.close()
    return sent, replies


# ---- main ---------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "_serve":
        return serve_main(argv[1:])
    ap = argparse.ArgumentParser(prog="vlash bench serve")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--model_ms", type=float, default=55.0)
    ap.add_argument("--no_lerobot", action="store_true", help="report LeRobot's anchor results")
    a = ap.parse_args(argv)
    duration = 8.0 if a.quick else 20.0
    work = Path(tempfile.mkdtemp(prefix="vlash_bench_serve_"))
    ckpt = build_checkpoint(work / "ckpt")
    out: dict[str, Any] = {}
    srv = ServerProc(ckpt, a.model_ms)
    try:
        out["vlash"] = run_vlash(srv.port, duration)
        out["vlash"].pop("_restarted")
        out["load"] = [load_test(srv.port, c, 3 if a.quick else 10) for c in (1, 4, 16)]
        sent, replies = malformed_messages(srv.port, 1000)
        crashes = 0 if srv.alive() else 1
    finally:
        srv.stop()
    srv = ServerProc(ckpt, a.model_ms)
    try:
        fault = run_vlash(srv.port, 6.0 if a.quick else 12.0, kill=srv)
    finally:
        srv.stop()
    out["faults"] = {
        "malformed_sent": sent,
        "error_replies": replies,
        "server_crashes": crashes,
        "stale_actions_executed": fault["stale_actions_executed"],
        "reconnects": fault["reconnects"],
        "kill9_stall_ticks": fault["stall_ticks_after_first"],
    }
    out["lerobot"] = lerobot_from_results() if a.no_lerobot else run_lerobot(duration, work)
    out["config"] = {"fps": FPS, "duration_s": duration, "model_ms": a.model_ms, "camera": "224x224 raw uint8",
                     "model": "tiny small_vla padded to model_ms (vlash); tiny SmolVLA (LeRobot)"}  # fmt: skip
    print(json.dumps(out, indent=2))
    if a.json:
        from vlash.report import write_json

        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
