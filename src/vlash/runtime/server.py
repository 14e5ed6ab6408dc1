"""The inference server behind `vlash serve`: one policy, many clients, on openpi's websocket
policy protocol (`vlash.runtime.wire`), so a stock `openpi-client` is served unchanged and
vlash clients get every mode (RTC guidance, offsets, quantization) through extension keys.

Threads: an asyncio event loop (the `websockets` library) owns every connection; one thread
runs the policy, request after request (one model; each session has at most one request in
flight, so the FIFO queue serves the clients in turn). A reply carries the server's own
per-stage durations (decode, queue, the policy's stages, encode), never a timestamp, so the
client needs no clock shared with the server.

Limits, all in `ServeLimits`, each one a defect a hostile or broken peer could otherwise
cause: the HTTP upgrade must complete within `handshake_timeout_s`; a message, once begun,
within `message_timeout_s` (the library's own limits apply per frame, not per message); a
session silent for `idle_timeout_s` is closed, and when the server is full a session idle for
`evict_idle_after_s` makes room for a new client; at most `max_unauthenticated` connections
(`max_unauthenticated_per_address` from one address) may be still opening; at most
`max_connections` in all, under the process's file-descriptor limit (asyncio's accept loop
logs and retries when the descriptors run out: it never stops accepting); a message over
`max_message_bytes` closes the connection before it is buffered whole; a batch over
`max_batch`, an image over `max_image_pixels` (a JPEG's size read from its header, before
decoding), a non-finite or wrongly shaped state get an error reply.

Auth: only 127.0.0.1 is served without a token. With one, a client proves it either by
openpi's header (``Authorization: Api-Key TOKEN``: what a stock openpi client sends; it can be
replayed by whoever captures it without TLS) or by vlash's challenge (an HMAC-SHA256 of a
fresh server nonce: a captured exchange does not replay). Five failures from one address
within a minute lock it out for a minute. Errors: a vlash client gets an error reply and the
session goes on (unless the stream cannot be trusted); an openpi client gets openpi's
behaviour, the message as a text frame, then close code 1011.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hashlib
import hmac
import http
import logging
import math
import os
import queue
import resource
import secrets
import ssl
import threading
import time
import traceback
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from vlash.runtime import wire
from vlash.runtime.interfaces import ChunkPolicy, InferenceRequest, InferenceResult
from vlash.runtime.workers import _run_policy

log = logging.getLogger(__name__)

TOKENLESS_HOST = "127.0.0.1"
ACCEPT_BACKLOG = 32
FD_RESERVE = 64
"""Descriptors kept free of connections (the model's files, loaders, logs); more than
ACCEPT_BACKLOG, so a burst of refused connections cannot exhaust them (EMFILE)."""
MIN_TOKEN_BYTES = 16
AUTH_CONTEXT = b"vlash-auth-v2"


def _open_descriptors() -> int:
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:  # not Linux: assume a modest process
        return 64


def input_keys(metadata: Mapping[str, Any]) -> frozenset[str]:
    """The observation keys the served policy reads (its config's ``input_features``)."""
    return frozenset((metadata.get("config") or {}).get("input_features") or {})


def needs_token(host: str) -> bool:
    """Every bind but 127.0.0.1 needs a token: other loopback addresses (127.0.0.2, ::1,
    "localhost", which may resolve to either) are reachable in ways 127.0.0.1 is not (other
    network namespaces, containers sharing the host's)."""
    return host != TOKENLESS_HOST


def check_token(token: str | None) -> None:
    if token is not None and len(token.encode()) < MIN_TOKEN_BYTES:
        raise ValueError(
            f"the token is {len(token.encode())} bytes; at least {MIN_TOKEN_BYTES} are required "
            '(e.g. python -c "import secrets; print(secrets.token_urlsafe(32))")'
        )


def challenge_answer(token: str, nonce: bytes) -> bytes:
    return hmac.new(token.encode(), AUTH_CONTEXT + nonce, hashlib.sha256).digest()


@dataclass(frozen=True)
class ServeLimits:
    max_clients: int = 64
    """Open sessions; a full server evicts the idlest session idle for `evict_idle_after_s`."""
    max_connections: int = 256
    """Every TCP connection, opening or open; capped at start to the descriptors left under
    the soft RLIMIT_NOFILE less FD_RESERVE."""
    max_unauthenticated: int = 64
    max_unauthenticated_per_address: int = 32
    handshake_timeout_s: float = 5.0
    auth_timeout_s: float = 5.0
    message_timeout_s: float = 10.0
    idle_timeout_s: float = 300.0
    evict_idle_after_s: float = 30.0
    max_message_bytes: int = wire.DEFAULT_MAX_MESSAGE_BYTES
    max_batch: int = 8
    max_image_pixels: int = 1920 * 1200
    auth_failures_before_lockout: int = 5
    lockout_s: float = 60.0

    def __post_init__(self) -> None:
        for name in ("max_clients", "max_connections", "max_batch", "max_image_pixels"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")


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
    evicted_sessions: int = 0
    auth_failures: int = 0
    timeouts: int = 0
    """Connections closed for a handshake, answer or message slower than its deadline."""


@dataclass
class _Session:
    id: int
    ws: ServerConnection
    peer: str
    openpi: bool
    """A stock openpi client (no vlash header): unbatched observations, openpi's errors."""
    last_active: float = field(default_factory=time.monotonic)
    busy: bool = False


@dataclass
class _Job:
    session: _Session
    request: InferenceRequest
    decode_s: float
    queued_at: float
    done: asyncio.Future[InferenceResult]
    loop: asyncio.AbstractEventLoop


class _Connection(ServerConnection):
    """Records when the bytes of a message in progress began (websockets applies its limits
    per frame; the deadline here is per whole message), and counts opening connections."""

    owner: PolicyServer

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.partial_since: float | None = None
        self.receiving_since: float | None = None
        self.vlash_auth: str | None = None
        self.opened = False
        peer = transport.get_extra_info("peername")
        self.peer_host = str(peer[0]) if peer else "?"
        super().connection_made(transport)
        if not self.owner._admit(self):
            assert isinstance(transport, asyncio.Transport)
            transport.abort()

    def data_received(self, data: bytes) -> None:
        if self.partial_since is None:
            self.partial_since = time.monotonic()
        super().data_received(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner._conns.discard(self)
        super().connection_lost(exc)


class PolicyServer:
    """Serves `policy` on host:port. `metadata` goes to every client in the handshake
    (see `vlash.policies.serving.metadata`). `start()` binds and returns; `stop()` ends every
    thread. `obs_map` renames an openpi client's observation keys (openpi name -> vlash name);
    by default ``prompt`` -> ``task`` and ``observation/x`` -> ``observation.x``, with
    ``observation/<camera>`` -> ``observation.images.<camera>`` for the policy's cameras."""

    def __init__(
        self,
        policy: ChunkPolicy,
        metadata: Mapping[str, Any],
        *,
        host: str = TOKENLESS_HOST,
        port: int = 0,
        token: str | None = None,
        ssl_context: ssl.SSLContext | None = None,
        limits: ServeLimits = ServeLimits(),
        obs_map: Mapping[str, str] | None = None,
    ):
        if needs_token(host) and not token:
            raise ValueError(
                f"binding {host} needs a token: set VLASH_SERVE_TOKEN (and the same on every "
                f"client); without one only {TOKENLESS_HOST} is served"
            )
        check_token(token)
        self.policy = policy
        self.metadata = dict(metadata)
        self.host, self.port = host, port
        self.token = token
        self.ssl_context = ssl_context
        soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
        cap = limits.max_connections
        if soft != resource.RLIM_INFINITY:  # what is left once the model and libraries are open
            cap = max(8, soft - _open_descriptors() - FD_RESERVE)
        self.limits = limits
        self.max_connections = min(limits.max_connections, cap)
        self.wire_limits = wire.Limits(limits.max_message_bytes, limits.max_image_pixels)
        self.obs_map = dict(obs_map or {})
        self._input_keys = input_keys(self.metadata)
        self.stats = ServerStats()
        self._conns: set[_Connection] = set()
        self._sessions: dict[int, _Session] = {}
        self._next_session = 1
        self._failures: dict[str, collections.deque[float]] = {}
        self._refusal_logged = -1e9
        self._jobs: queue.Queue[_Job | None] = queue.Queue()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: Server | None = None
        self._threads: list[threading.Thread] = []

    # ---- lifecycle ------------------------------------------------------------------------
    def start(self) -> PolicyServer:
        ready = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            self._loop = loop
            try:
                loop.run_until_complete(self._open())
            except BaseException as e:
                failure.append(e)
                ready.set()
                loop.close()
                return
            ready.set()
            try:
                loop.run_forever()
            finally:
                loop.run_until_complete(loop.shutdown_asyncgens())
                loop.close()

        io = threading.Thread(target=run, name="vlash-serve-io", daemon=True)
        io.start()
        ready.wait()
        if failure:
            raise failure[0]
        infer = threading.Thread(target=self._infer_loop, name="vlash-serve-inference", daemon=True)
        infer.start()
        self._threads = [io, infer]
        return self

    async def _open(self) -> None:
        conn = type("_Conn", (_Connection,), {"owner": self})
        self._server = await serve(
            self._handler,
            self.host,
            self.port,
            ssl=self.ssl_context,
            compression=None,
            max_size=self.limits.max_message_bytes,
            max_queue=4,
            open_timeout=self.limits.handshake_timeout_s,
            ping_interval=20,
            ping_timeout=20,
            close_timeout=2,
            process_request=self._process_request,
            create_connection=conn,
            server_header="vlash",
            # asyncio accepts up to `backlog` connections per loop pass before the aborted
            # ones are closed: kept under the 64 descriptors left free (see max_connections)
            backlog=ACCEPT_BACKLOG,
        )
        self.port = self._server.sockets[0].getsockname()[1]
        self._watch = asyncio.get_running_loop().create_task(self._watchdog())

    @property
    def sessions(self) -> int:
        return len(self._sessions)

    def stop(self) -> None:
        loop, server = self._loop, self._server
        if loop is not None and server is not None and loop.is_running():

            async def shutdown() -> None:
                self._watch.cancel()
                server.close()
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(server.wait_closed(), 3)

            with contextlib.suppress(Exception):
                asyncio.run_coroutine_threadsafe(shutdown(), loop).result(5)
            loop.call_soon_threadsafe(loop.stop)
        self._jobs.put(None)
        for t in self._threads:
            t.join(3.0)

    def serve_forever(self) -> None:
        try:
            while self._threads and self._threads[0].is_alive():
                time.sleep(0.2)
        finally:
            self.stop()

    # ---- admission ------------------------------------------------------------------------
    def _admit(self, conn: _Connection) -> bool:
        """At TCP accept: room for one more connection, and for one more opening from its
        address (so slow openers cannot hold every descriptor)."""
        opening = [c for c in self._conns if not c.opened]
        same = sum(c.peer_host == conn.peer_host for c in opening)
        if (
            len(self._conns) >= self.max_connections
            or len(opening) >= self.limits.max_unauthenticated
            or same >= self.limits.max_unauthenticated_per_address
        ):
            self.stats.refused_connections += 1
            now = time.monotonic()
            if now - self._refusal_logged > 5.0:
                self._refusal_logged = now
                log.warning(
                    "refusing connections: %d open (%d opening, %d from %s); limits %d in all "
                    "(file-descriptor limit less 64), %d opening, %d opening per address",
                    len(self._conns),
                    len(opening),
                    same,
                    conn.peer_host,
                    self.max_connections,
                    self.limits.max_unauthenticated,
                    self.limits.max_unauthenticated_per_address,
                )
            return False
        self._conns.add(conn)
        return True

    def _locked_out(self, peer: str) -> bool:
        times = self._failures.get(peer)
        if not times:
            return False
        now = time.monotonic()
        while times and now - times[0] > self.limits.lockout_s:
            times.popleft()
        return len(times) >= self.limits.auth_failures_before_lockout

    def _auth_failed(self, peer: str) -> None:
        self.stats.auth_failures += 1
        self._failures.setdefault(peer, collections.deque()).append(time.monotonic())
        log.warning("authentication failed from %s", peer)

    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        conn: _Connection = connection  # type: ignore[assignment]
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        peer = conn.peer_host
        if self._locked_out(peer):
            self.stats.refused_connections += 1
            return connection.respond(
                http.HTTPStatus.TOO_MANY_REQUESTS,
                "too many failed authentications from this address; try again later\n",
            )
        version = request.headers.get("X-Vlash-Protocol")
        if version is not None and version != str(wire.PROTOCOL_VERSION):
            self.stats.refused_connections += 1
            return connection.respond(
                http.HTTPStatus.BAD_REQUEST,
                f"vlash protocol {version!r}: this server speaks {wire.PROTOCOL_VERSION} (update "
                "vlash on one side)\n",
            )
        if self.token is None:
            conn.vlash_auth = "none"
            return None
        header = request.headers.get("Authorization")
        if header is not None:
            scheme, _, given = header.partition(" ")
            if scheme == "Api-Key" and hmac.compare_digest(given.encode(), self.token.encode()):
                conn.vlash_auth = "header"
                return None
        elif request.headers.get("X-Vlash-Auth") == "challenge":
            conn.vlash_auth = "challenge"
            return None
        self._auth_failed(peer)
        self.stats.refused_connections += 1
        return connection.respond(
            http.HTTPStatus.UNAUTHORIZED,
            "unauthenticated: missing or wrong token (openpi: api_key=TOKEN; vlash: "
            "VLASH_SERVE_TOKEN)\n",
        )

    # ---- sessions -------------------------------------------------------------------------
    async def _authenticate(self, conn: _Connection) -> bool:
        if conn.vlash_auth != "challenge":
            return True
        assert self.token is not None
        nonce = secrets.token_bytes(16)
        await conn.send(
            wire.packb({"vlash_challenge": nonce, "vlash_protocol": wire.PROTOCOL_VERSION})
        )
        try:
            data = await asyncio.wait_for(conn.recv(), self.limits.auth_timeout_s)
            answer = wire.unpackb(data, wire.Limits(4096)) if isinstance(data, bytes) else None
        except (TimeoutError, wire.ProtocolError):
            answer = None
        mac = answer.get("vlash_auth") if isinstance(answer, dict) else None
        if isinstance(mac, bytes) and hmac.compare_digest(mac, challenge_answer(self.token, nonce)):
            return True
        self._auth_failed(conn.peer_host)
        self.stats.refused_connections += 1
        await conn.close(1008, "unauthenticated: wrong token (VLASH_SERVE_TOKEN)")
        return False

    def _open_session(self, conn: _Connection, openpi: bool) -> _Session | None:
        if len(self._sessions) >= self.limits.max_clients:
            now = time.monotonic()
            idle = [
                s
                for s in self._sessions.values()
                if not s.busy and now - s.last_active >= self.limits.evict_idle_after_s
            ]
            if not idle:
                return None
            victim = min(idle, key=lambda s: s.last_active)
            self._sessions.pop(victim.id, None)
            self.stats.evicted_sessions += 1
            log.info("session %d idle: evicted for a new client", victim.id)
            asyncio.get_running_loop().create_task(
                victim.ws.close(1001, "idle session evicted: the server is full")
            )
        session = _Session(self._next_session, conn, conn.peer_host, openpi)
        self._next_session += 1
        self._sessions[session.id] = session
        self.stats.sessions_opened += 1
        return session

    def _metadata_frame(self, session: _Session) -> dict[str, Any]:
        return {
            "vlash_protocol": wire.PROTOCOL_VERSION,
            "session": session.id,
            "max_message_bytes": self.limits.max_message_bytes,
            "max_batch": self.limits.max_batch,
            "max_image_pixels": self.limits.max_image_pixels,
            "policy": self.metadata,
        }

    async def _handler(self, connection: ServerConnection) -> None:
        conn: _Connection = connection  # type: ignore[assignment]
        session: _Session | None = None
        try:
            if not await self._authenticate(conn):
                return
            openpi = conn.request is None or "X-Vlash-Protocol" not in conn.request.headers
            session = self._open_session(conn, openpi)
            if session is None:
                self.stats.refused_connections += 1
                await conn.close(1013, f"server full ({self.limits.max_clients} clients)")
                return
            conn.opened = True
            await conn.send(wire.packb(self._metadata_frame(session)))
            log.info("session %d opened for %s", session.id, session.peer)
            await self._serve(conn, session)
        except ConnectionClosed:
            pass
        finally:
            if session is not None and self._sessions.pop(session.id, None) is not None:
                self.stats.sessions_closed += 1
                log.info("session %d closed (%s)", session.id, session.peer)

    async def _serve(self, conn: _Connection, session: _Session) -> None:
        while True:
            conn.receiving_since = time.monotonic()
            try:
                data = await asyncio.wait_for(conn.recv(), self.limits.idle_timeout_s)
            except TimeoutError:
                log.info(
                    "session %d idle for %.0f s: closed", session.id, self.limits.idle_timeout_s
                )
                await conn.close(1001, "idle")
                return
            conn.receiving_since = conn.partial_since = None
            session.last_active = time.monotonic()
            t_start = time.perf_counter()
            rid = None
            try:
                if not isinstance(data, bytes):
                    raise wire.ProtocolError(
                        "text frames are not part of the protocol (msgpack binary only)"
                    )
                msg = wire.unpackb(data, self.wire_limits)
                if not session.openpi and isinstance(msg, dict):
                    ext = msg.get(wire.EXTENSION_KEY)
                    rid = ext.get("request_id") if isinstance(ext, dict) else None
                req = self._request(msg, session)
            except wire.ProtocolError as e:
                if not await self._error(conn, session, f"malformed message: {e}", rid):
                    return
                continue
            self.stats.requests += 1
            loop = asyncio.get_running_loop()
            job = _Job(
                session,
                req,
                time.perf_counter() - t_start,
                time.perf_counter(),
                loop.create_future(),
                loop,
            )
            session.busy = True
            self._jobs.put(job)
            try:
                res = await job.done
            finally:
                session.busy = False
            session.last_active = time.monotonic()
            if res.error is not None:
                if not await self._error(conn, session, res.error, req.request_id, policy=True):
                    return
                continue
            await self._reply(conn, session, job, res)

    async def _reply(
        self, conn: _Connection, session: _Session, job: _Job, res: InferenceResult
    ) -> None:
        t_enc = time.perf_counter()
        stages: dict[str, float] = {"decode": job.decode_s, "queue": res.started_s - job.queued_at}
        stages.update(res.stages or {"inference": res.compute_s})
        chunk = np.asarray(res.chunk)
        timing = {"infer_ms": 1e3 * res.compute_s}
        if session.openpi:
            reply: dict[str, Any] = {"actions": chunk[0], "server_timing": timing}
        else:
            ext = {
                "request_id": job.request.request_id,
                "compute_s": res.compute_s,
                "stages": stages,
            }
            reply = {"actions": chunk, "server_timing": timing, wire.EXTENSION_KEY: ext}
        try:
            wire.packb(reply)
        except wire.ProtocolError as e:  # e.g. a policy returning an object array
            await self._error(
                conn, session, f"the chunk cannot be sent: {e}", job.request.request_id
            )
            return
        stages["encode"] = time.perf_counter() - t_enc
        await conn.send(wire.packb(reply))
        self.stats.replies += 1

    async def _error(
        self,
        conn: _Connection,
        session: _Session,
        message: str,
        request_id: Any,
        *,
        policy: bool = False,
    ) -> bool:
        """Send an error; False when the session ends with it (openpi's behaviour)."""
        self.stats.error_replies += 1
        if session.openpi:
            await conn.send(message)
            await conn.close(1011, "Internal server error. Traceback included in previous frame.")
            return False
        rid = (
            request_id if isinstance(request_id, int) and not isinstance(request_id, bool) else None
        )
        await conn.send(wire.packb({wire.EXTENSION_KEY: {"request_id": rid, "error": message}}))
        return True

    async def _watchdog(self) -> None:
        """Closes connections whose current message has taken longer than its deadline."""
        while True:
            await asyncio.sleep(0.5)
            now = time.monotonic()
            for c in list(self._conns):
                started = c.partial_since
                if started is None or c.receiving_since is None:
                    continue
                if now - max(started, c.receiving_since) > self.limits.message_timeout_s:
                    self.stats.timeouts += 1
                    c.partial_since = None
                    log.info(
                        "%s: a message slower than %g s: closed",
                        c.peer_host,
                        self.limits.message_timeout_s,
                    )
                    c.transport.abort()

    # ---- requests -------------------------------------------------------------------------
    def _request(self, msg: Any, session: _Session) -> InferenceRequest:
        if not isinstance(msg, dict):
            raise wire.ProtocolError("a request must be a map")
        if session.openpi:
            if wire.EXTENSION_KEY in msg:
                raise wire.ProtocolError("a vlash request from a client without the vlash header")
            state = msg.get("observation/state", msg.get("observation.state"))
            if isinstance(state, np.ndarray) and state.ndim != 1:
                raise wire.ProtocolError(
                    f"an openpi observation is unbatched: the state must be 1-D, got {list(state.shape)}"
                )
            req = InferenceRequest(0, 0, wire.from_openpi(msg, self.obs_map, self._input_keys))
        else:
            req = wire.decode_request(msg)
        self._validate(req.observation)
        return req

    def _validate(self, obs: Mapping[str, Any]) -> None:
        space = self.metadata.get("action_space") or {}
        state = obs.get("observation.state")
        if not isinstance(state, np.ndarray):
            raise wire.ProtocolError("observation.state is missing or not an array")
        dim = space.get("state_dim")
        if state.ndim != 2 or (isinstance(dim, int) and state.shape[1] != dim):
            raise wire.ProtocolError(
                f"observation.state must be [B, {dim if dim is not None else 'S'}], got {list(state.shape)}"
            )
        batch = state.shape[0]
        if not 1 <= batch <= self.limits.max_batch:
            raise wire.ProtocolError(
                f"a batch of {batch}: this server takes 1 to {self.limits.max_batch}"
            )
        for k, v in obs.items():
            if isinstance(v, np.ndarray):
                if v.ndim == 0 or v.shape[0] != batch:
                    raise wire.ProtocolError(f"{k} has batch {v.shape[:1]}, the state {batch}")
                if v.dtype.kind == "f" and not np.isfinite(v).all():
                    raise wire.ProtocolError(f"{k} holds NaN or inf")
                if v.ndim == 4 and math.prod(v.shape[1:3]) > self.limits.max_image_pixels:
                    raise wire.ProtocolError(
                        f"{k}: {v.shape[1]}x{v.shape[2]} pixels exceeds the limit of {self.limits.max_image_pixels}"
                    )
            elif isinstance(v, list) and len(v) not in (1, batch):
                raise wire.ProtocolError(f"{k} has {len(v)} entries for a batch of {batch}")

    # ---- inference ------------------------------------------------------------------------
    def _infer_loop(self) -> None:
        while (job := self._jobs.get()) is not None:
            if self._sessions.get(job.session.id) is not job.session:
                self.stats.dropped_requests += 1
                res = InferenceResult(job.request.request_id, None, "session closed", 0.0, 0.0)
            else:
                try:
                    res = _run_policy(self.policy, job.request)
                except BaseException:
                    res = InferenceResult(
                        job.request.request_id, None, traceback.format_exc(), 0.0, 0.0
                    )
            with contextlib.suppress(RuntimeError):  # the loop is closed: the server stopped
                job.loop.call_soon_threadsafe(_resolve, job.done, res)


def _resolve(fut: asyncio.Future[InferenceResult], res: InferenceResult) -> None:
    if not fut.done():
        fut.set_result(res)
