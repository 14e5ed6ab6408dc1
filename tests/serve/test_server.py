"""PolicyServer + RemoteWorker on loopback: same chunks as a local worker, security,
malformed messages, reconnects, late replies."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from vlash.core.action_space import ActionSpace
from vlash.runtime import wire
from vlash.runtime.interfaces import InferenceRequest, RTCGuidance
from vlash.runtime.remote import HandshakeError, RemoteWorker
from vlash.runtime.server import PolicyServer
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


def test_remote_chunks_equal_local_ones_sync_vlash_rtc(server):
    local = ThreadWorker(HashPolicy())
    remote = RemoteWorker("127.0.0.1", server.port)
    try:
        assert remote.spec == local.spec
        for req in requests():
            local.submit(req)
            remote.submit(req)
            a, b = wait(local, req.request_id), wait(remote, req.request_id)
            assert a.error is None and b.error is None
            assert b.chunk is not None and b.chunk.dtype == a.chunk.dtype
            np.testing.assert_array_equal(a.chunk, b.chunk)
            assert {"decode", "queue", "inference", "encode", "round_trip"} <= set(b.stages)
            assert b.stages["round_trip"] >= b.stages["inference"]
    finally:
        local.close()
        remote.close()


def test_images_are_resized_to_the_policy_input_before_sending(server):
    remote = RemoteWorker("127.0.0.1", server.port)
    try:
        big = obs(0)
        big["observation.images.front"] = np.full((1, 64, 64, 3), 7, np.uint8)
        remote.submit(InferenceRequest(0, 0, big))
        res = wait(remote, 0)
        assert res.error is None
        assert remote.bytes_sent < 64 * 64 * 3  # sent at 8x8
    finally:
        remote.close()


def test_token_required_off_loopback():
    with pytest.raises(ValueError, match="VLASH_SERVE_TOKEN"):
        PolicyServer(HashPolicy(), META, host="0.0.0.0")
    PolicyServer(HashPolicy(), META, host="0.0.0.0", token="s3cret")  # allowed (not started)


def test_token_checked_on_every_connection():
    srv = PolicyServer(HashPolicy(), META, token="s3cret").start()
    try:
        for bad in (None, "wrong"):
            with pytest.raises(HandshakeError, match="unauthenticated"):
                RemoteWorker("127.0.0.1", srv.port, token=bad)
        ok = RemoteWorker("127.0.0.1", srv.port, token="s3cret")
        ok.submit(InferenceRequest(0, 0, obs()))
        assert wait(ok, 0).error is None
        ok.close()
        assert srv.stats.refused_connections == 2
    finally:
        srv.stop()


def raw_conn(port: int, hello: bool = True) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    if hello:
        wire.send(s, wire.encode({"type": "hello", "protocol": wire.PROTOCOL_VERSION}))
        assert wire.recv(s, 1 << 20)[0]["type"] == "welcome"
    return s


def reply(s: socket.socket) -> dict:
    return wire.recv(s, 1 << 20)[0]


def closed(s: socket.socket) -> bool:
    try:
        return s.recv(1) == b""
    except OSError:
        return True


def test_malformed_messages_get_error_replies_and_the_server_goes_on(server):
    good = RemoteWorker("127.0.0.1", server.port)
    try:
        # fatal for their connection: error reply, then closed
        s = raw_conn(server.port, hello=False)
        s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        assert reply(s)["type"] == "error" and closed(s)
        s = raw_conn(server.port, hello=False)  # infer before hello
        wire.send(s, wire.encode(wire.encode_request(InferenceRequest(0, 0, obs()))))
        assert "hello" in reply(s)["message"] and closed(s)
        s = raw_conn(server.port, hello=False)
        wire.send(s, wire.encode({"type": "hello", "protocol": 99}))
        assert "protocol version" in reply(s)["message"] and closed(s)
        s = raw_conn(server.port)
        s.sendall(wire.MAGIC + (2**31).to_bytes(4, "big"))
        assert "exceeds the limit" in reply(s)["message"] and closed(s)
        # recoverable: error reply, the session goes on
        s = raw_conn(server.port)
        pieces = wire.encode({"type": "infer", "x": np.zeros(8, np.uint8)})
        raw = b"".join(bytes(p) for p in pieces)
        for bad in (
            raw.replace(b'"|u1"', b'"|O1"'),  # object dtype
            raw.replace(b'"shape":[8]', b'"shape":[9]'),
            raw,  # valid frame, not a valid request
        ):
            s.sendall(bad)
            assert reply(s)["type"] == "error"
        wire.send(s, wire.encode({"type": "nope"}))
        assert "unknown message type" in reply(s)["message"]
        wire.send(s, wire.encode(wire.encode_request(InferenceRequest(5, 0, obs()))))
        r = reply(s)
        assert r["type"] == "result" and r["request_id"] == 5 and r["error"] is None
        s.close()
        good.submit(InferenceRequest(9, 0, obs()))
        assert wait(good, 9).error is None
        assert server.stats.error_replies >= 8
    finally:
        good.close()


def test_a_vanished_client_has_its_session_freed(server):
    s = raw_conn(server.port)
    assert server.sessions == 1
    s.close()
    deadline = time.monotonic() + 3
    while server.sessions and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.sessions == 0 and server.stats.sessions_closed == 1


def test_server_lost_then_back_the_request_is_superseded_and_a_new_session_opens():
    policy = HashPolicy(sleep_s=0.2)
    srv = PolicyServer(policy, META).start()
    port = srv.port
    remote = RemoteWorker("127.0.0.1", port, backoff_s=(0.02, 0.1), reconnect_timeout_s=10)
    try:
        first = remote.session
        remote.submit(InferenceRequest(0, 0, obs()))
        time.sleep(0.05)
        srv.stop()  # the server goes away with the request in flight
        time.sleep(0.3)
        assert not remote.connected and remote.poll(0) == []  # parked, not answered
        srv = PolicyServer(HashPolicy(), META, port=port).start()
        res = wait(remote, 0)
        assert res.chunk is None and "stale" in (res.error or "")
        assert remote.reconnects == 1 and remote.session == first == 1  # a new server's
        remote.submit(InferenceRequest(1, 5, obs()))
        assert wait(remote, 1).error is None
    finally:
        remote.close()
        srv.stop()


def test_unreachable_server_fails_pending_requests_then_submit_raises():
    from vlash.runtime.errors import WorkerDiedError

    srv = PolicyServer(HashPolicy(sleep_s=0.2), META).start()
    remote = RemoteWorker("127.0.0.1", srv.port, backoff_s=(0.02, 0.05), reconnect_timeout_s=0.3)
    try:
        remote.submit(InferenceRequest(0, 0, obs()))
        time.sleep(0.05)
        srv.stop()
        res = wait(remote, 0)
        assert "unreachable" in (res.error or "")
        with pytest.raises(WorkerDiedError):
            remote.submit(InferenceRequest(1, 0, obs()))
    finally:
        remote.close()


def test_late_and_duplicate_replies_are_discarded():
    """A fake server that answers an unknown request id, then the real one twice: only one
    result reaches the engine."""
    lst = socket.create_server(("127.0.0.1", 0))
    port = lst.getsockname()[1]

    def fake() -> None:
        conn, _ = lst.accept()
        wire.recv(conn, 1 << 20)
        wire.send(conn, wire.encode({"type": "welcome", "session": 1, "policy": META}))
        req = wire.decode_request(wire.recv(conn, 1 << 20)[0])
        chunk = np.zeros((1, H, A), np.float32)
        for rid in (req.request_id + 100, req.request_id, req.request_id):
            wire.send(conn, wire.encode({"type": "result", "request_id": rid, "chunk": chunk}))
        time.sleep(0.3)
        conn.close()

    t = threading.Thread(target=fake, daemon=True)
    t.start()
    remote = RemoteWorker("127.0.0.1", port, reconnect_timeout_s=0.1)
    try:
        remote.submit(InferenceRequest(3, 0, obs()))
        assert wait(remote, 3).error is None
        time.sleep(0.1)
        assert remote.poll(0) == [] and remote.late_discarded == 2
    finally:
        remote.close()
        t.join(2)
        lst.close()
