"""PolicyServer + RemoteWorker on loopback: same chunks as a local worker, security,
malformed messages, reconnects, late and stale replies, and each hostile-peer defect
(D1-D10 of the serve issue) as a regression test."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from vlash.core.action_space import ActionSpace
from vlash.runtime import wire
from vlash.runtime.interfaces import InferenceRequest, RTCGuidance
from vlash.runtime.remote import HandshakeError, RemoteWorker
from vlash.runtime.server import PolicyServer, ServeLimits, challenge_answer, needs_token
from vlash.runtime.workers import ThreadWorker

H, A = 8, 2


class HashPolicy:
    """Deterministic: the chunk depends on every input it is given (state, the measured
    state beside it, image, task, RTC guidance)."""

    horizon = H
    action_space = ActionSpace.absolute(A)
    supports_rtc = True

    def __init__(self, sleep_s: float = 0.0):
        self.sleep_s = sleep_s

    def infer(self, obs, rtc=None):
        time.sleep(self.sleep_s)
        s = np.asarray(obs["observation.state"], np.float64)
        extra = float(np.asarray(obs["observation.images.front"], np.float64).mean())
        extra += float(np.asarray(obs.get("observation.state_observed", 0.0)).sum()) * 0.1
        extra += len(obs["task"][0])
        base = s[:, None, :] + np.arange(H)[None, :, None] * 0.01 + extra
        if rtc is not None:
            base = base + rtc.prev_actions * 0.5 + rtc.delay + 0.01 * rtc.num_valid
        return base.astype(np.float32)


META = {
    "path": "test",
    "policy_type": "hash",
    "horizon": H,
    "supports_rtc": True,
    "action_space": wire.action_space_to_json(ActionSpace.absolute(A)),
    "trained_offsets": [0, 1, 2],
    "config": {
        "type": "hash",
        "input_features": {"observation.images.front": {"type": "VISUAL", "shape": [3, 8, 8]}},
    },
}


def obs(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "observation.state": rng.normal(size=(1, A)).astype(np.float32),
        "observation.images.front": rng.integers(0, 255, (1, 8, 8, 3), dtype=np.uint8),
        "task": ["pick the cube"],
    }


def wait(worker, rid: int, timeout_s: float = 5.0):
    deadline = time.perf_counter() + timeout_s
    while time.perf_counter() < deadline:
        for r in worker.poll(0):
            if r.request_id == rid:
                return r
        time.sleep(0.001)
    raise AssertionError(f"no result for request {rid}")


@pytest.fixture
def server():
    srv = PolicyServer(HashPolicy(), META).start()
    yield srv
    srv.stop()


def requests() -> list[InferenceRequest]:
    sync = InferenceRequest(0, 0, obs(0))
    rolled = obs(1)
    rolled["observation.state_observed"] = rolled["observation.state"] - 0.3  # VLASH
    guide = RTCGuidance(np.random.default_rng(2).normal(size=(1, H, A)), 5, 2, 4)
    return [sync, InferenceRequest(1, 3, rolled), InferenceRequest(2, 7, obs(2), guide)]


TOKEN = "a-token-of-32-bytes-for-the-test"
VLASH = {"X-Vlash-Protocol": "2"}


def url(srv) -> str:
    return f"127.0.0.1:{srv.port}"


def ws(srv, headers=VLASH, **kw):
    """A raw WebSocket to `srv` (the metadata frame already read)."""
    conn = connect(f"ws://127.0.0.1:{srv.port}", additional_headers=headers, legacy=True, **kw)
    first = wire.unpackb(conn.recv(timeout=5))
    assert first["vlash_protocol"] == wire.PROTOCOL_VERSION and first["policy"] == META
    return conn


def request(rid: int, o: dict | None = None) -> bytes:
    return wire.packb(wire.encode_request(InferenceRequest(rid, 0, obs() if o is None else o)))


def answer(conn) -> dict:
    data = conn.recv(timeout=10)
    assert isinstance(data, bytes), data
    return wire.unpackb(data)


def test_remote_chunks_equal_local_ones_sync_vlash_rtc(server):
    local = ThreadWorker(HashPolicy())
    remote = RemoteWorker(url(server))
    try:
        assert remote.spec == local.spec and not remote.openpi
        for req in requests():
            local.submit(req)
            remote.submit(req)
            a, b = wait(local, req.request_id), wait(remote, req.request_id)
            assert a.error is None and b.error is None
            assert b.chunk is not None and b.chunk.dtype == a.chunk.dtype
            np.testing.assert_array_equal(a.chunk, b.chunk)
            assert {"decode", "queue", "inference", "round_trip"} <= set(b.stages)
            assert b.stages["round_trip"] >= b.stages["inference"]
    finally:
        local.close()
        remote.close()


def test_ws_url_and_host_port_both_work(server):
    for address in (url(server), f"ws://127.0.0.1:{server.port}"):
        remote = RemoteWorker(address)
        remote.submit(InferenceRequest(0, 0, obs()))
        assert wait(remote, 0).error is None
        remote.close()
    with pytest.raises(ValueError, match="HOST:PORT"):
        RemoteWorker("gpu-box")


def test_images_are_resized_to_the_policy_input_before_sending(server):
    remote = RemoteWorker(url(server))
    try:
        big = obs(0)
        big["observation.images.front"] = np.full((1, 64, 64, 3), 7, np.uint8)
        remote.submit(InferenceRequest(0, 0, big))
        assert wait(remote, 0).error is None
        assert remote.bytes_sent < 64 * 64 * 3  # sent at 8x8
    finally:
        remote.close()


def test_healthz_answers_ok(server):
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=5) as r:
        assert r.status == 200 and r.read() == b"OK\n"


# ---- D10: auth ------------------------------------------------------------------------------


def test_every_bind_but_127_0_0_1_needs_a_token_of_16_bytes():
    for host in ("0.0.0.0", "127.0.0.2", "::1", "localhost", "10.0.0.5"):
        assert needs_token(host)
        with pytest.raises(ValueError, match="VLASH_SERVE_TOKEN"):
            PolicyServer(HashPolicy(), META, host=host)
    assert not needs_token("127.0.0.1")
    with pytest.raises(ValueError, match="at least 16"):
        PolicyServer(HashPolicy(), META, host="0.0.0.0", token="x")
    PolicyServer(HashPolicy(), META, host="0.0.0.0", token=TOKEN)  # allowed (not started)


def test_token_by_challenge_or_openpi_header_and_wrong_ones_refused():
    srv = PolicyServer(HashPolicy(), META, token=TOKEN).start()
    try:
        for bad in (None, "w" * 32):
            with pytest.raises(HandshakeError, match="unauthenticated"):
                RemoteWorker(url(srv), token=bad)
        ok = RemoteWorker(url(srv), token=TOKEN)  # vlash: the HMAC of a server nonce
        ok.submit(InferenceRequest(0, 0, obs()))
        assert wait(ok, 0).error is None
        ok.close()
        conn = ws(srv, {**VLASH, "Authorization": f"Api-Key {TOKEN}"})  # openpi's header
        conn.send(request(1))
        assert answer(conn)["vlash"]["request_id"] == 1
        conn.close()
        assert srv.stats.auth_failures == 2
    finally:
        srv.stop()


def test_a_captured_challenge_answer_does_not_replay():
    srv = PolicyServer(HashPolicy(), META, token=TOKEN).start()
    try:
        headers = {**VLASH, "X-Vlash-Auth": "challenge"}
        first = connect(f"ws://127.0.0.1:{srv.port}", additional_headers=headers, legacy=True)
        nonce = wire.unpackb(first.recv(timeout=5))["vlash_challenge"]
        captured = wire.packb({"vlash_auth": challenge_answer(TOKEN, nonce)})
        first.send(captured)
        assert "policy" in wire.unpackb(first.recv(timeout=5))
        first.close()
        replay = connect(f"ws://127.0.0.1:{srv.port}", additional_headers=headers, legacy=True)
        assert wire.unpackb(replay.recv(timeout=5))["vlash_challenge"] != nonce
        replay.send(captured)
        with pytest.raises(ConnectionClosed) as e:
            replay.recv(timeout=5)
        assert e.value.rcvd is not None and e.value.rcvd.code == 1008
    finally:
        srv.stop()


def test_failed_tokens_lock_the_address_out():
    srv = PolicyServer(HashPolicy(), META, token=TOKEN, limits=ServeLimits(lockout_s=30)).start()
    try:
        for _ in range(5):
            with pytest.raises(HandshakeError, match="unauthenticated"):
                RemoteWorker(url(srv), token="w" * 32)
        with pytest.raises(HandshakeError, match="429"):  # now even the right token waits
            RemoteWorker(url(srv), token=TOKEN)
    finally:
        srv.stop()


# ---- D6, D7: malformed and wrong input ----------------------------------------------------


def test_malformed_messages_get_error_replies_and_the_session_goes_on(server):
    from vlash.bench.serve import malformed_messages

    sent, replies = malformed_messages(server.port, 24)
    assert sent == replies == 24
    conn = ws(server)
    for bad_obs, why in [
        ({**obs(), "observation.state": np.zeros(2, np.float32)}, "must be \\[B, 2\\]"),  # 1-D
        ({**obs(), "observation.state": np.full((1, 2), np.nan, np.float32)}, "NaN"),
        ({**obs(), "observation.state": np.zeros((9, 2), np.float32)}, "batch of 9"),
        ({k: v for k, v in obs().items() if k != "observation.state"}, "missing"),
    ]:
        conn.send(request(3, bad_obs))
        msg = answer(conn)["vlash"]
        assert msg["request_id"] == 3 and msg["error"] is not None
        assert __import__("re").search(why, msg["error"]), msg["error"]
    conn.send(request(4))
    r = answer(conn)
    assert r["vlash"]["request_id"] == 4 and r["actions"].shape == (1, H, A)
    conn.close()


def test_a_client_of_another_vlash_protocol_is_refused_by_the_server(server):
    from websockets.exceptions import InvalidStatus

    for bad in ("1", "true", "2.0"):
        with pytest.raises(InvalidStatus) as e:
            connect(f"ws://127.0.0.1:{server.port}", additional_headers={"X-Vlash-Protocol": bad})
        assert e.value.response.status_code == 400 and b"speaks 2" in e.value.response.body


def test_protocol_versions_other_than_2_are_refused_by_the_client():
    srv = PolicyServer(HashPolicy(), META).start()
    try:
        remote = RemoteWorker(url(srv))
        for bad in (True, 1.0, 1, "2"):
            with pytest.raises(HandshakeError, match="protocol"):
                remote._identify({"vlash_protocol": bad, "policy": META, "session": 1}, None)
        remote.close()
    finally:
        srv.stop()


# ---- D2, D4: slow and lying peers ---------------------------------------------------------


def test_a_slow_opener_and_a_slow_message_are_cut_at_their_deadlines():
    limits = ServeLimits(handshake_timeout_s=1.0, message_timeout_s=1.0)
    srv = PolicyServer(HashPolicy(), META, limits=limits).start()
    try:
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        t0 = time.monotonic()
        s.sendall(b"GET / HTTP/1.1\r\n")  # and never the rest
        while s.recv(1 << 16):  # until the server closes it (recv raises on a timeout)
            pass
        assert time.monotonic() - t0 < 5  # the 1 s deadline, not a per-read timeout
        conn = ws(srv)
        raw = conn.socket
        mask = b"\x01\x02\x03\x04"
        raw.sendall(bytes([0x82, 0x80 | 100]) + mask)  # a 100-byte message, dripped
        t0 = time.monotonic()
        with pytest.raises((ConnectionClosed, OSError)):
            for _ in range(40):
                raw.sendall(b"\x00")
                time.sleep(0.1)
                if srv.stats.timeouts:
                    conn.recv(timeout=2)
        assert srv.stats.timeouts == 1 and time.monotonic() - t0 < 3.5
    finally:
        srv.stop()


def test_a_frame_longer_than_the_limit_closes_before_its_body_is_buffered():
    srv = PolicyServer(HashPolicy(), META, limits=ServeLimits(max_message_bytes=1 << 16)).start()
    try:
        conn = ws(srv)
        # a 2**40-byte binary frame header (64-bit length), masked, and no body
        conn.socket.sendall(bytes([0x82, 0x80 | 127]) + (1 << 40).to_bytes(8, "big") + b"mask")
        with pytest.raises(ConnectionClosed) as e:
            conn.recv(timeout=5)
        assert e.value.rcvd is None or e.value.rcvd.code == 1009
        good = RemoteWorker(url(srv))  # the server is unaffected
        good.submit(InferenceRequest(0, 0, obs()))
        assert wait(good, 0).error is None
        good.close()
    finally:
        srv.stop()


# ---- D3: sizes ----------------------------------------------------------------------------


def test_an_image_over_the_pixel_limit_is_refused(server):
    small = PolicyServer(HashPolicy(), META, limits=ServeLimits(max_image_pixels=32)).start()
    try:
        conn = ws(small)
        conn.send(request(1))  # 8x8 = 64 pixels > 32
        assert "exceeds the limit of 32" in answer(conn)["vlash"]["error"]
        conn.close()
    finally:
        small.stop()


# ---- D5: idle sessions --------------------------------------------------------------------


def test_a_full_server_evicts_an_idle_session_for_a_new_client():
    limits = ServeLimits(max_clients=2, evict_idle_after_s=0.3)
    srv = PolicyServer(HashPolicy(), META, limits=limits).start()
    try:
        idle = [ws(srv), ws(srv)]
        with pytest.raises(HandshakeError, match="full"):  # nobody idle long enough yet
            RemoteWorker(url(srv))
        time.sleep(0.5)
        fresh = RemoteWorker(url(srv))
        fresh.submit(InferenceRequest(0, 0, obs()))
        assert wait(fresh, 0).error is None
        assert srv.stats.evicted_sessions == 1
        fresh.close()
        for c in idle:
            c.close()
    finally:
        srv.stop()


def test_a_vanished_client_has_its_session_freed(server):
    conn = ws(server)
    assert server.sessions == 1
    conn.socket.close()
    deadline = time.monotonic() + 5
    while server.sessions and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.sessions == 0 and server.stats.sessions_closed == 1


# ---- D1: file descriptors run out -----------------------------------------------------------
# The server admits connections only up to its descriptor budget (what is left under the soft
# RLIMIT_NOFILE less 64) and aborts the rest at accept; it logs the refusals, and after the
# flood it serves again.

_EMFILE_SERVER = """
import resource, sys, time
sys.path.insert(0, sys.argv[1])
resource.setrlimit(resource.RLIMIT_NOFILE, (96, 96))
from tests.serve.test_server import HashPolicy, META
from vlash.runtime.server import PolicyServer, ServeLimits
srv = PolicyServer(HashPolicy(), META).start()
print(srv.port, flush=True)
time.sleep(120)
"""


def test_the_server_survives_running_out_of_file_descriptors():
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen(
        [sys.executable, "-c", _EMFILE_SERVER, str(root)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline())
        held = []
        for _ in range(150):  # far past the 96 descriptors the process may hold
            try:
                held.append(socket.create_connection(("127.0.0.1", port), timeout=2))
            except OSError:
                break
        time.sleep(1.0)
        for s in held:
            s.close()
        deadline = time.monotonic() + 30  # the dead connections drain, then it serves
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                time.sleep(0.2)
        remote = None
        for _ in range(3):  # within 30 s in all: recovered, not necessarily on the first try
            try:
                remote = RemoteWorker(f"127.0.0.1:{port}", connect_timeout_s=10)
                break
            except TimeoutError:
                continue
        if remote is None:
            proc.kill()
            raise AssertionError(proc.communicate(timeout=10)[1][-3000:])
        remote.submit(InferenceRequest(0, 0, obs()))
        assert wait(remote, 0, 10).error is None
        remote.close()
        assert proc.poll() is None
    finally:
        proc.kill()
        _, err = proc.communicate(timeout=10)
    # connections past the descriptor budget were refused at accept, and said so (a burst
    # can still run the descriptors out between two passes of asyncio's accept loop: it logs
    # "out of system resource", backs off a second and accepts again, as above)
    assert "refusing connections" in err and "file-descriptor limit" in err


# ---- D8: stale replies --------------------------------------------------------------------


class StallOnce(HashPolicy):
    """The first call stalls (a GC pause, a swapped-out model), the others do not."""

    def __init__(self, stall_s: float):
        super().__init__()
        self.calls, self.stall_s = 0, stall_s

    def infer(self, obs, rtc=None):
        self.calls += 1
        if self.calls == 1:
            time.sleep(self.stall_s)
        return super().infer(obs, rtc)


def test_a_reply_older_than_max_age_is_discarded_never_returned_as_a_chunk():
    srv = PolicyServer(StallOnce(1.0), META).start()
    remote = RemoteWorker(url(srv), max_age_s=0.5)
    try:
        remote.submit(InferenceRequest(0, 0, obs()))
        res = wait(remote, 0)
        assert res.chunk is None and "stale reply discarded" in (res.error or "")
        assert remote.stale_discarded == 1
        remote.submit(InferenceRequest(1, 0, obs()))
        assert wait(remote, 1).chunk is not None
    finally:
        remote.close()
        srv.stop()


# ---- D9: reconnects -----------------------------------------------------------------------


def test_server_lost_then_back_the_request_is_superseded_and_a_new_session_opens():
    srv = PolicyServer(HashPolicy(sleep_s=0.3), META).start()
    port = srv.port
    remote = RemoteWorker(url(srv), backoff_s=(0.02, 0.1), reconnect_timeout_s=10)
    try:
        first = remote.session
        remote.submit(InferenceRequest(0, 0, obs()))
        time.sleep(0.05)
        srv.stop()  # the server goes away with the request in flight
        time.sleep(0.3)
        assert not remote.connected and remote.poll(0) == []  # parked, not answered
        srv = PolicyServer(HashPolicy(), META, port=port).start()
        res = wait(remote, 0, 10)
        assert res.chunk is None and "stale" in (res.error or "")
        assert remote.reconnects == 1 and remote.session == first == 1  # a new server's
        remote.submit(InferenceRequest(1, 5, obs()))
        assert wait(remote, 1).error is None
    finally:
        remote.close()
        srv.stop()


def test_unreachable_server_fails_pending_requests_then_submit_raises():
    from vlash.deploy.config import RunConfig
    from vlash.runtime.errors import WorkerDiedError

    # the default outlasts two restarts of a server (~22 s measured with a LeRobot model)
    assert RunConfig().server_reconnect_s >= 2 * 22
    srv = PolicyServer(HashPolicy(sleep_s=0.3), META).start()
    remote = RemoteWorker(url(srv), backoff_s=(0.02, 0.05), reconnect_timeout_s=0.3)
    try:
        remote.submit(InferenceRequest(0, 0, obs()))
        time.sleep(0.05)
        srv.stop()
        res = wait(remote, 0)
        assert "gave up" in (res.error or "") and "--server_reconnect_s" in res.error
        with pytest.raises(WorkerDiedError):
            remote.submit(InferenceRequest(1, 0, obs()))
    finally:
        remote.close()


def test_late_and_duplicate_replies_are_discarded():
    """A fake server that answers an unknown request id, then the real one twice: only one
    result reaches the engine."""
    from websockets.sync.server import serve

    def handler(conn) -> None:
        conn.send(wire.packb({"vlash_protocol": 2, "session": 1, "policy": META}))
        req = wire.decode_request(wire.unpackb(conn.recv()))
        chunk = np.zeros((1, H, A), np.float32)
        for rid in (req.request_id + 100, req.request_id, req.request_id):
            conn.send(wire.packb({"actions": chunk, "vlash": {"request_id": rid}}))
        time.sleep(0.5)

    with serve(handler, "127.0.0.1", 0) as fake:
        threading.Thread(target=fake.serve_forever, daemon=True).start()
        port = fake.socket.getsockname()[1]
        remote = RemoteWorker(f"127.0.0.1:{port}", reconnect_timeout_s=0.1)
        try:
            remote.submit(InferenceRequest(3, 0, obs()))
            assert wait(remote, 3).error is None
            time.sleep(0.1)
            assert remote.poll(0) == [] and remote.late_discarded == 2
        finally:
            remote.close()
            fake.shutdown()


def test_a_sigstopped_server_s_late_reply_is_discarded_then_it_serves_fresh_ones(tmp_path):
    """`vlash serve` in its own process, stopped (SIGSTOP) for 1.5 s with a request in
    flight: the reply it sends on SIGCONT is past max_age_s and is never handed over as a chunk."""
    import os
    import signal

    from vlash.bench import serve as bench

    srv = bench.ServerProc(bench.build_checkpoint(tmp_path / "ckpt"), 0.0)
    remote = RemoteWorker(f"127.0.0.1:{srv.port}", max_age_s=0.5)
    try:
        request = bench.obs_for(remote.metadata, 0)
        remote.submit(InferenceRequest(0, 0, request))
        assert wait(remote, 0, 30).chunk is not None  # warm: the first call loads lazily
        os.kill(srv.proc.pid, signal.SIGSTOP)
        remote.submit(InferenceRequest(1, 0, request))
        time.sleep(1.5)
        os.kill(srv.proc.pid, signal.SIGCONT)
        late = wait(remote, 1, 30)
        assert late.chunk is None and "stale reply discarded" in (late.error or "")
        assert remote.stale_discarded == 1
        remote.submit(InferenceRequest(2, 0, request))
        assert wait(remote, 2, 30).chunk is not None
    finally:
        remote.close()
        srv.stop()
