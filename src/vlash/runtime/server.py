"""The inference server behind `vlash serve`: one policy, many clients, each its own session.

Threads: one accepts connections; one per connection reads and decodes its frames; one runs
the policy, request after request, off every I/O thread (one model, requests serialised in
arrival order) and writes each reply. What a reply carries besides the chunk is the
server's own per-stage durations (decode, queue, the policy's stages or inference, encode),
never a timestamp, so the client needs no clock shared with the server.

Safety: 127.0.0.1 by default; binding any other address needs a token, which every
connection must then present in its ``hello`` (compared in constant time); optional TLS; a
size limit on every frame; no pickle. A malformed message gets an error reply (or, when the
stream cannot be trusted any more — bad magic, oversized, unauthenticated — an error reply
and a closed connection); the other sessions are never affected.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import logging
import queue
import select
import socket
import ssl
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vlash.runtime import wire
from vlash.runtime.interfaces import ChunkPolicy, InferenceRequest
from vlash.runtime.workers import _run_policy

log = logging.getLogger(__name__)

HELLO_TIMEOUT_S = 10.0
IO_TIMEOUT_S = 5.0
"""A frame must arrive whole, and a reply be taken, within this long (else: closed)."""
IDLE_TIMEOUT_S = 600.0
"""A session with no message for this long is freed (a client that vanished silently)."""


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class ServerStats:
    sessions_opened: int = 0
    sessions_closed: int = 0
    requests: int = 0
    replies: int = 0
    error_replies: int = 0
    refused_connections: int = 0
    dropped_requests: int = 0
    """Requests of sessions that closed before their turn (never run)."""


@dataclass
class _Session:
    id: int
    sock: socket.socket
    peer: str
    alive: bool = True
    send_lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass
class _Job:
    session: _Session
    request: InferenceRequest
    decode_s: float
    queued_at: float


class PolicyServer:
    """Serves `policy` on host:port. `metadata` goes to every client in the handshake
    (see `vlash.serve.metadata`). `start()` binds and returns; `stop()` ends every thread."""

    def __init__(
        self,
        policy: ChunkPolicy,
        metadata: Mapping[str, Any],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        token: str | None = None,
        ssl_context: ssl.SSLContext | None = None,
        max_message_bytes: int = wire.DEFAULT_MAX_MESSAGE_BYTES,
        max_clients: int = 64,
        max_queue: int = 256,
    ):
        if not is_loopback(host) and not token:
            raise ValueError(
                f"binding {host} (not loopback) needs a token: set VLASH_SERVE_TOKEN (and the "
                "same on every client); without one only 127.0.0.1 is served"
            )
        self.policy = policy
        self.metadata = dict(metadata)
        self.host, self.port = host, port
        self.token = token
        self.ssl_context = ssl_context
        self.max_message_bytes = int(max_message_bytes)
        self.max_clients = int(max_clients)
        self.stats = ServerStats()
        self._jobs: queue.Queue[_Job | None] = queue.Queue(maxsize=max_queue)
        self._sessions: dict[int, _Session] = {}
        self._lock = threading.Lock()
        self._next_session = 1
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._stopping = threading.Event()

    # ---- lifecycle --------------------------------------------------------------------
    def start(self) -> PolicyServer:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.host, self.port))
        sock.listen(16)
        sock.settimeout(0.2)
        self._listener = sock
        self.port = sock.getsockname()[1]
        for target, name in ((self._accept_loop, "accept"), (self._infer_loop, "inference")):
            t = threading.Thread(target=target, name=f"vlash-serve-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    @property
    def sessions(self) -> int:
        with self._lock:
            return len(self._sessions)

    def stop(self) -> None:
        self._stopping.set()
        with self._lock:
            sessions = list(self._sessions.values())
        for s in sessions:
            self._close(s)
        self._jobs.put(None)
        if self._listener is not None:
            self._listener.close()
        for t in self._threads:
            t.join(2.0)

    def serve_forever(self) -> None:
        try:
            while not self._stopping.is_set():
                time.sleep(0.2)
        finally:
            self.stop()

    # ---- connections ------------------------------------------------------------------
    def _accept_loop(self) -> None:
        assert self._listener is not None
        while not self._stopping.is_set():
            try:
                conn, addr = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(
                target=self._serve_connection,
                args=(conn, f"{addr[0]}:{addr[1]}"),
                name="vlash-serve-conn",
                daemon=True,
            ).start()

    def _reply_error(self, sock: socket.socket, message: str, request_id: Any = None) -> None:
        self.stats.error_replies += 1
        with contextlib.suppress(OSError):
            wire.send(
                sock, wire.encode({"type": "error", "message": message, "request_id": request_id})
            )

    def _serve_connection(self, conn: socket.socket, peer: str) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        conn.settimeout(HELLO_TIMEOUT_S)
        session: _Session | None = None
        try:
            if self.ssl_context is not None:
                conn = self.ssl_context.wrap_socket(conn, server_side=True)
            session = self._handshake(conn, peer)
            if session is None:
                return
            conn.settimeout(IO_TIMEOUT_S)
            self._read_loop(session)
        except (OSError, ssl.SSLError, ConnectionError):
            pass
        finally:
            if session is not None:
                self._close(session)
            else:
                conn.close()

    def _handshake(self, conn: socket.socket, peer: str) -> _Session | None:
        try:
            msg, _ = wire.recv(conn, min(self.max_message_bytes, 64 * 1024))
        except wire.ProtocolError as e:
            self.stats.refused_connections += 1
            self._reply_error(conn, f"handshake: {e}")
            return None
        if msg.get("type") != "hello":
            self.stats.refused_connections += 1
            self._reply_error(conn, "handshake: the first message must be 'hello'")
            return None
        if self.token is not None:
            given = msg.get("token")
            if not isinstance(given, str) or not hmac.compare_digest(
                given.encode(), self.token.encode()
            ):
                self.stats.refused_connections += 1
                self._reply_error(
                    conn, "unauthenticated: missing or wrong token (VLASH_SERVE_TOKEN)"
                )
                log.warning("refused %s: missing or wrong token", peer)
                return None
        if msg.get("protocol") != wire.PROTOCOL_VERSION:
            self.stats.refused_connections += 1
            self._reply_error(
                conn,
                f"protocol version {msg.get('protocol')!r}: this server speaks "
                f"{wire.PROTOCOL_VERSION} (update vlash on one side)",
            )
            return None
        session: _Session | None = None
        with self._lock:
            if len(self._sessions) < self.max_clients:
                session = _Session(self._next_session, conn, peer)
                self._next_session += 1
                self._sessions[session.id] = session
        if session is None:
            self.stats.refused_connections += 1
            self._reply_error(conn, f"server full ({self.max_clients} clients)")
            return None
        self.stats.sessions_opened += 1
        welcome = {
            "type": "welcome",
            "protocol": wire.PROTOCOL_VERSION,
            "session": session.id,
            "max_message_bytes": self.max_message_bytes,
            "policy": self.metadata,
        }
        with session.send_lock:
            wire.send(conn, wire.encode(welcome))
        log.info("session %d opened for %s", session.id, peer)
        return session

    def _read_loop(self, session: _Session) -> None:
        sock = session.sock
        last = time.monotonic()
        while not self._stopping.is_set() and session.alive:
            pending = isinstance(sock, ssl.SSLSocket) and sock.pending() > 0
            if not pending and not select.select([sock], [], [], 0.5)[0]:
                if time.monotonic() - last > IDLE_TIMEOUT_S:
                    log.info("session %d idle for %.0f s: freed", session.id, IDLE_TIMEOUT_S)
                    return
                continue
            last = time.monotonic()
            t_start = time.perf_counter()
            try:
                msg, _ = wire.recv(sock, self.max_message_bytes)
            except wire.MessageTooLarge as e:
                self._send_error(session, str(e))
                return  # the body was not read: the stream cannot continue
            except wire.ProtocolError as e:
                if "magic" in str(e):
                    self._send_error(session, str(e))
                    return
                self._send_error(session, f"malformed message: {e}")
                continue
            t_decoded = time.perf_counter()
            kind = msg.get("type")
            if kind == "bye":
                return
            if kind == "ping":
                self._send(session, {"type": "pong"})
                continue
            if kind != "infer":
                self._send_error(session, f"unknown message type {kind!r}")
                continue
            try:
                req = wire.decode_request(msg)
            except wire.ProtocolError as e:
                self._send_error(session, f"malformed message: {e}", msg.get("request_id"))
                continue
            self.stats.requests += 1
            job = _Job(session, req, t_decoded - t_start, time.perf_counter())
            try:
                self._jobs.put_nowait(job)
            except queue.Full:
                self._send_error(session, "server busy: request queue full", req.request_id)

    def _close(self, session: _Session) -> None:
        with self._lock:
            if self._sessions.pop(session.id, None) is None:
                return
        session.alive = False
        self.stats.sessions_closed += 1
        with contextlib.suppress(OSError):
            session.sock.shutdown(socket.SHUT_RDWR)
        session.sock.close()
        log.info("session %d closed (%s)", session.id, session.peer)

    def _send(self, session: _Session, message: Mapping[str, Any]) -> bool:
        return self._send_pieces(session, wire.encode(message))

    def _send_pieces(self, session: _Session, pieces: list[bytes | memoryview]) -> bool:
        try:
            with session.send_lock:
                wire.send(session.sock, pieces)
            return True
        except OSError:
            self._close(session)
            return False

    def _send_error(self, session: _Session, message: str, request_id: Any = None) -> None:
        self.stats.error_replies += 1
        rid = (
            request_id if isinstance(request_id, int) and not isinstance(request_id, bool) else None
        )
        self._send(session, {"type": "error", "message": message, "request_id": rid})

    # ---- inference --------------------------------------------------------------------
    def _infer_loop(self) -> None:
        while (job := self._jobs.get()) is not None:
            if not job.session.alive:
                self.stats.dropped_requests += 1
                continue  # its client is gone: its session was freed, nothing to run
            t_run = time.perf_counter()
            res = _run_policy(self.policy, job.request)
            t_enc = time.perf_counter()
            stages: dict[str, float] = {"decode": job.decode_s, "queue": t_run - job.queued_at}
            if res.stages:
                stages.update(res.stages)
            else:
                stages["inference"] = res.compute_s
            chunk = None if res.chunk is None else np.asarray(res.chunk)
            reply = {
                "type": "result",
                "request_id": job.request.request_id,
                "chunk": chunk,
                "error": res.error,
                "compute_s": res.compute_s,
                "stages": stages,
            }
            try:
                wire.encode(reply)
            except wire.ProtocolError as e:  # e.g. a policy returning an object array
                reply = {**reply, "chunk": None, "error": f"the chunk cannot be sent: {e}"}
            stages["encode"] = time.perf_counter() - t_enc
            # the header again, now with the encode time (arrays are not copied: cheap)
            if self._send_pieces(job.session, wire.encode(reply)):
                self.stats.replies += 1
