"""`RemoteWorker`: the Worker protocol over a WebSocket to `vlash serve`, or to any server
speaking openpi's websocket policy protocol, so every mode runs remotely as it runs locally.

The engine on the robot side builds each request as for a local worker (the observation
under the state the mode chose — rolled forward for VLASH — and the RTC guidance), so the
server runs exactly what a local worker would run and the chunk is the same. Against a stock
openpi server the observation travels unbatched under openpi's key names (`obs_map`), the
rolled-forward state as its state; RTC needs vlash's extension and is refused there.

Threads: `submit` only queues (the control loop never waits on the network); a sender
thread resizes images to the policy's input, encodes and writes; a reader thread takes
replies. The round trip is measured here (the engine's delay estimate counts the ticks
anyway); a vlash server reports its own per-stage durations, so no two clocks are compared.

Faults: the connection lost -> the request in flight stays unanswered (the engine runs out
the planned chunk, then holds) while the worker reconnects with backoff; once a new session
is open, that request is answered with an error (its observation is stale: the engine
retries on a fresh one, `inference_retries`). A reply for a request already answered, or
from an older connection, is discarded here, so it can never be executed; so is a reply older
than `max_age_s` (its first action to run would lie past its chunk's time: counted in
`stale_discarded`, answered as an error). No reconnect within `reconnect_timeout_s` -> every
pending request fails and `submit` raises WorkerDiedError.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import ssl
import threading
import time
from collections.abc import Mapping
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from vlash.core.action_space import ActionSpace
from vlash.runtime import wire
from vlash.runtime.errors import WorkerDiedError
from vlash.runtime.interfaces import InferenceRequest, InferenceResult, PolicySpec

log = logging.getLogger(__name__)


class HandshakeError(ConnectionError):
    """The server refused this client (token, full, locked out) or does not speak the protocol."""


def server_url(address: str, *, tls: bool = False) -> str:
    """'HOST:PORT', '[v6]:PORT', 'ws://HOST:PORT' or 'wss://HOST:PORT' -> a WebSocket URL."""
    if "://" not in address:
        host, sep, port = address.rpartition(":")
        if not sep or not port.isdigit() or not host:
            raise ValueError(f"--server must be HOST:PORT or ws://HOST:PORT, got {address!r}")
        address = f"{'wss' if tls else 'ws'}://{address}"
    parts = urlsplit(address)
    if parts.scheme not in ("ws", "wss") or not parts.hostname or parts.port is None:
        raise ValueError(f"--server must be HOST:PORT or ws[s]://HOST:PORT, got {address!r}")
    return address


def resize_images(
    observation: Mapping[str, Any], sizes: Mapping[str, tuple[int, int]]
) -> dict[str, Any]:
    """uint8 camera frames [B, H, W, C] resized to the policy's (H, W), before they are sent
    (a frame the policy would shrink anyway costs its full size on the wire)."""
    out = dict(observation)
    for key, (h, w) in sizes.items():
        img = out.get(key)
        if not isinstance(img, np.ndarray) or img.ndim != 4 or img.shape[1:3] == (h, w):
            continue
        try:
            import cv2

            out[key] = np.stack(
                [cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) for f in img]
            ).reshape(img.shape[0], h, w, img.shape[3])
        except ImportError:  # nearest neighbour without OpenCV
            rows = (np.arange(h) * img.shape[1] // h).clip(0, img.shape[1] - 1)
            cols = (np.arange(w) * img.shape[2] // w).clip(0, img.shape[2] - 1)
            out[key] = np.ascontiguousarray(img[:, rows][:, :, cols])
    return out


def camera_sizes(metadata: Mapping[str, Any]) -> dict[str, tuple[int, int]]:
    """Camera key -> (H, W) from the handshake's policy config (LeRobot-style
    ``input_features`` with VISUAL shapes (C, H, W)); cameras without a size are left out."""
    config = metadata.get("config") or {}
    out = {}
    for key, ft in (config.get("input_features") or {}).items():
        shape = ft.get("shape") if isinstance(ft, dict) else None
        if ft.get("type") == "VISUAL" and isinstance(shape, list) and len(shape) == 3:
            out[key] = (int(shape[1]), int(shape[2]))
    return out


def _connect(
    url: str,
    *,
    token: str | None,
    ssl_context: ssl.SSLContext | None,
    timeout_s: float,
    max_message_bytes: int,
) -> tuple[Any, dict[str, Any]]:
    """Open the WebSocket, answer vlash's challenge when the server needs the token, and
    return (connection, the server's first frame: its metadata)."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from vlash.runtime.server import challenge_answer

    headers = {"X-Vlash-Protocol": str(wire.PROTOCOL_VERSION)}
    if token:
        headers["X-Vlash-Auth"] = "challenge"
    try:
        ws = connect(
            url,
            additional_headers=headers,
            compression=None,
            max_size=max_message_bytes,
            open_timeout=timeout_s,
            close_timeout=1,
            ssl=ssl_context if url.startswith("wss://") else None,
            proxy=None,
            legacy=True,  # a connection that outlives this call (no `with` block)
        )
    except InvalidStatus as e:
        body = e.response.body.decode("utf-8", "replace").strip() if e.response.body else ""
        raise HandshakeError(
            f"the server at {url} refused: HTTP {e.response.status_code} {body}"
        ) from None
    try:
        first = _recv_frame(ws, timeout_s, max_message_bytes)
        if isinstance(first, dict) and "vlash_challenge" in first:
            nonce = first["vlash_challenge"]
            if not isinstance(nonce, bytes) or not token:
                raise HandshakeError(f"the server at {url} sent a malformed challenge")
            ws.send(wire.packb({"vlash_auth": challenge_answer(token, nonce)}))
            first = _recv_frame(ws, timeout_s, max_message_bytes)
    except BaseException:
        ws.close()
        raise
    if not isinstance(first, dict):
        ws.close()
        raise HandshakeError(f"the server at {url} sent no metadata map first")
    return ws, first


def _recv_frame(ws: Any, timeout_s: float | None, max_bytes: int) -> Any:
    from websockets.exceptions import ConnectionClosed

    try:
        data = ws.recv(timeout=timeout_s)
    except ConnectionClosed as e:
        reason = e.rcvd.reason if e.rcvd is not None else "closed"
        raise HandshakeError(f"the server closed the connection: {reason}") from None
    if isinstance(data, str):
        raise HandshakeError(f"the server sent an error: {data.strip()}")
    return wire.unpackb(data, wire.Limits(max_bytes, 1 << 40))


class RemoteWorker:
    """A Worker whose policy runs behind `address` (HOST:PORT or ws[s]://HOST:PORT). The
    handshake happens in the constructor (ConnectionError / HandshakeError when it fails);
    `metadata` is what the server said about its policy, `spec` the engine's view of it.

    `openpi` is True for a stock openpi server (no vlash extension in its metadata): it says
    nothing of its chunk size or action space, so `horizon` (or an ``action_horizon`` in its
    metadata) is required and `use_action_space` must be called before `spec` is read."""

    kind = "remote"
    simulated_delay_steps = None

    def __init__(
        self,
        address: str,
        *,
        token: str | None = None,
        ssl_context: ssl.SSLContext | None = None,
        connect_timeout_s: float = 5.0,
        reconnect_timeout_s: float = 60.0,
        backoff_s: tuple[float, float] = (0.05, 1.0),
        max_message_bytes: int = wire.DEFAULT_MAX_MESSAGE_BYTES,
        jpeg_quality: int | None = None,
        resize: bool = True,
        obs_map: Mapping[str, str] | None = None,
        horizon: int | None = None,
        max_age_s: float | None = None,
    ):
        self.url = server_url(address, tls=ssl_context is not None)
        self._token = token
        self._ssl = ssl_context
        self._connect_timeout_s = connect_timeout_s
        self.reconnect_timeout_s = reconnect_timeout_s
        self._backoff = backoff_s
        self._max_bytes = max_message_bytes
        self.jpeg_quality = jpeg_quality
        self.obs_map = dict(obs_map or {})
        self.max_age_s = max_age_s
        """Replies older than this (seconds from submit) are discarded, never executed."""
        ws, first = self._open()
        self.openpi, self.metadata, self.session = self._identify(first, horizon)
        self._space: ActionSpace | None = None
        self._sizes = camera_sizes(self.metadata) if resize and not self.openpi else {}
        self.reconnects = 0
        self.late_discarded = 0
        """Replies dropped here: their request was already answered, or from an old connection."""
        self.stale_discarded = 0
        """Replies dropped here for being older than `max_age_s`."""
        self.bytes_sent = 0
        self.requests_sent = 0
        self.round_trips_s: list[float] = []
        self._lock = threading.Lock()
        self._pending: dict[int, tuple[float, int | None]] = {}
        """request id -> (perf_counter at submit, connection (epoch) it was sent on; None:
        not yet sent)."""
        self._in_order: list[int] = []
        """Request ids sent on the current connection, oldest first (openpi replies carry no
        id: each answers the oldest)."""
        self._results: list[InferenceResult] = []
        self._outbox: queue.Queue[InferenceRequest | None] = queue.Queue()
        self._ws: Any = ws
        self._epoch = 0
        self._dead: str | None = None
        self._closed = False
        self._reconnecting = False
        self._sender = threading.Thread(
            target=self._send_loop, name="vlash-remote-send", daemon=True
        )
        self._sender.start()
        self._start_reader(ws, self._epoch)

    def _identify(
        self, first: dict[str, Any], horizon: int | None
    ) -> tuple[bool, dict[str, Any], int]:
        version = first.get("vlash_protocol")
        if version is None:  # a stock openpi server
            h = horizon if horizon is not None else first.get("action_horizon")
            if not isinstance(h, int) or isinstance(h, bool) or h < 1:
                raise HandshakeError(
                    f"{self.url} is an openpi server (no vlash extension) and does not say its "
                    "chunk size: pass --server_horizon=H"
                )
            meta = {
                "policy_type": "openpi",
                "horizon": h,
                "openpi_metadata": first,
                "path": self.url,
            }
            return True, meta, 0
        if (
            not isinstance(version, int)
            or isinstance(version, bool)
            or version != wire.PROTOCOL_VERSION
        ):
            raise HandshakeError(
                f"the server at {self.url} speaks vlash protocol {version!r}, this client "
                f"{wire.PROTOCOL_VERSION} (update vlash on one side)"
            )
        policy, session = first.get("policy"), first.get("session")
        if not isinstance(policy, dict) or not isinstance(session, int):
            raise HandshakeError(f"the server at {self.url} sent incomplete metadata")
        return False, dict(policy), session

    def use_action_space(self, space: ActionSpace) -> None:
        """The action space of a stock openpi server's actions (it cannot say)."""
        self._space = space

    @property
    def spec(self) -> PolicySpec:
        if not self.openpi:
            return spec_of(self.metadata)
        if self._space is None:
            raise RuntimeError("an openpi server's action space is unknown: call use_action_space")
        return PolicySpec(int(self.metadata["horizon"]), self._space, False, False)

    # ---- Worker protocol --------------------------------------------------------------
    def submit(self, req: InferenceRequest) -> None:
        if self._dead is not None:
            raise WorkerDiedError(self._dead)
        if self._closed:
            raise WorkerDiedError("the remote worker is closed")
        with self._lock:
            self._pending[req.request_id] = (time.perf_counter(), None)
        self._outbox.put(req)

    def poll(self, tick: int) -> list[InferenceResult]:
        with self._lock:
            out, self._results = self._results, []
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._outbox.put(None)
        ws = self._ws
        if ws is not None:
            self._drop(ws)
        self._sender.join(2.0)

    @property
    def connected(self) -> bool:
        return self._ws is not None

    # ---- connection -------------------------------------------------------------------
    def _open(self) -> tuple[Any, dict[str, Any]]:
        return _connect(
            self.url,
            token=self._token,
            ssl_context=self._ssl,
            timeout_s=self._connect_timeout_s,
            max_message_bytes=self._max_bytes,
        )

    def _start_reader(self, ws: Any, epoch: int) -> None:
        threading.Thread(
            target=self._read_loop, args=(ws, epoch), name="vlash-remote-recv", daemon=True
        ).start()

    @staticmethod
    def _drop(ws: Any) -> None:
        with contextlib.suppress(Exception):
            ws.close()

    def _lost(self, ws: Any, why: str) -> None:
        """The connection `ws` is gone: reconnect in the background (once)."""
        with self._lock:
            if self._ws is not ws or self._closed:
                return
            self._ws = None
            start = not self._reconnecting
            self._reconnecting = True
        self._drop(ws)
        log.warning("connection to %s lost (%s); reconnecting", self.url, why)
        if start:
            threading.Thread(
                target=self._reconnect, name="vlash-remote-reconnect", daemon=True
            ).start()

    def _reconnect(self) -> None:
        deadline = time.monotonic() + self.reconnect_timeout_s
        delay, cap = self._backoff
        last = ""
        while not self._closed and time.monotonic() < deadline:
            time.sleep(min(delay, max(0.0, deadline - time.monotonic())))
            delay = min(cap, delay * 2)
            try:
                ws, first = self._open()
                openpi, meta, session = self._identify(first, self.metadata.get("horizon"))
            except (OSError, wire.ProtocolError, TimeoutError) as e:
                last = f"{type(e).__name__}: {e}"
                continue
            same = openpi == self.openpi and (
                meta.get("openpi_metadata") == self.metadata.get("openpi_metadata")
                if openpi
                else meta == self.metadata
            )
            if not same:
                self._drop(ws)
                self._give_up("the server now serves a different policy than at the start")
                return
            with self._lock:
                old = self.session
                self.session = session
                self._epoch += 1
                self._ws = ws
                self._in_order = []
                self._reconnecting = False
                self.reconnects += 1
                now = time.perf_counter()
                for rid, (t, _) in self._pending.items():
                    self._results.append(
                        _failed(
                            rid,
                            t,
                            now,
                            f"connection to the server lost (session {old}); reconnected as "
                            f"session {session}: the request's observation is stale, not sent",
                        )
                    )
                self._pending.clear()
            log.info("reconnected to %s (session %d)", self.url, self.session)
            self._start_reader(ws, self._epoch)
            return
        self._give_up(
            f"gave up on the server at {self.url}: unreachable for {self.reconnect_timeout_s:g} s "
            f"({last or 'closed'}); raise --server_reconnect_s if it restarts slower than that"
        )

    def _give_up(self, reason: str) -> None:
        with self._lock:
            self._dead = reason
            self._reconnecting = False
            now = time.perf_counter()
            for rid, (t, _) in self._pending.items():
                self._results.append(_failed(rid, t, now, reason))
            self._pending.clear()
        log.error("remote worker: %s", reason)

    # ---- threads ----------------------------------------------------------------------
    def _encode(self, req: InferenceRequest) -> bytes:
        if self.openpi:
            if req.rtc is not None:
                raise wire.ProtocolError(
                    "RTC needs vlash's extension: a stock openpi server cannot take the guidance "
                    "(serve the policy with vlash serve)"
                )
            return wire.packb(wire.to_openpi(req.observation, self.obs_map))
        obs = resize_images(req.observation, self._sizes) if self._sizes else dict(req.observation)
        if self.jpeg_quality is not None:
            obs = wire.compress_images(obs, self.jpeg_quality)
        return wire.packb(wire.encode_request(req, obs))

    def _send_loop(self) -> None:
        while (req := self._outbox.get()) is not None:
            with self._lock:
                ws, epoch = self._ws, self._epoch
                if req.request_id not in self._pending:
                    continue  # already answered (a reconnect superseded it)
                if ws is None:
                    continue  # parked: answered when a new session opens
                t_submit = self._pending[req.request_id][0]
                self._pending[req.request_id] = (t_submit, epoch)
            try:
                data = self._encode(req)
            except wire.ProtocolError as e:
                with self._lock:
                    if self._pending.pop(req.request_id, None) is not None:
                        self._results.append(
                            _failed(
                                req.request_id, t_submit, time.perf_counter(), f"cannot send: {e}"
                            )
                        )
                continue
            try:
                with self._lock:
                    self._in_order.append(req.request_id)
                ws.send(data)
                self.bytes_sent += len(data)
                self.requests_sent += 1
            except Exception as e:  # ConnectionClosed, OSError
                self._lost(ws, f"send: {e}")
                with self._lock:  # a new session opened meanwhile: this one is answered now
                    entry = self._pending.get(req.request_id)
                    if entry is not None and self._ws is not None and self._epoch != epoch:
                        del self._pending[req.request_id]
                        self._results.append(
                            _failed(req.request_id, entry[0], time.perf_counter(), f"send: {e}")
                        )

    def _read_loop(self, ws: Any, epoch: int) -> None:
        while True:
            try:
                data = ws.recv()
                msg = (
                    data
                    if isinstance(data, str)
                    else wire.unpackb(data, wire.Limits(self._max_bytes, 1 << 40))
                )
            except Exception as e:  # ConnectionClosed, OSError, ProtocolError
                self._lost(ws, f"{type(e).__name__}: {e}")
                return
            t_recv = time.perf_counter()
            ext: Any
            with self._lock:
                if self._epoch != epoch:
                    self.late_discarded += 1
                    continue
                if isinstance(msg, str):  # openpi's error frame; the server closes next
                    rid, ext, error = (self._in_order[0] if self._in_order else None), {}, msg
                elif self.openpi:
                    rid, ext, error = (self._in_order[0] if self._in_order else None), {}, None
                else:
                    ext = msg.get(wire.EXTENSION_KEY) if isinstance(msg, dict) else None
                    if not isinstance(ext, dict):
                        self.late_discarded += 1
                        continue
                    rid, error = ext.get("request_id"), ext.get("error")
                entry = self._pending.get(rid) if isinstance(rid, int) else None
                if entry is None or entry[1] != epoch:
                    if error is not None and rid is None:
                        log.warning("server error: %s", error)
                    else:
                        self.late_discarded += 1
                    continue
                assert isinstance(rid, int)
                del self._pending[rid]
                with contextlib.suppress(ValueError):
                    self._in_order.remove(rid)
                t_submit = entry[0]
                rtt = t_recv - t_submit
                self.round_trips_s.append(rtt)
                if error is not None:
                    self._results.append(_failed(rid, t_submit, t_recv, f"server: {error}"))
                elif self.max_age_s is not None and rtt > self.max_age_s:
                    self.stale_discarded += 1
                    self._results.append(
                        _failed(
                            rid,
                            t_submit,
                            t_recv,
                            f"stale reply discarded: {rtt:.3f} s after its observation, past "
                            f"its chunk's time (--server_max_age_s={self.max_age_s:g})",
                        )
                    )
                else:
                    reply = msg if isinstance(msg, dict) else {}
                    self._results.append(_result(rid, reply, ext, t_recv, rtt, self.openpi))


def _failed(rid: int, t0: float, t1: float, error: str) -> InferenceResult:
    return InferenceResult(rid, None, error, t0, t1)


def _result(
    rid: int,
    msg: Mapping[str, Any],
    ext: Mapping[str, Any],
    t_recv: float,
    rtt: float,
    openpi: bool,
) -> InferenceResult:
    raw = ext.get("stages")
    stages = {
        str(k): float(v)
        for k, v in (raw.items() if isinstance(raw, dict) else ())
        if isinstance(v, int | float) and not isinstance(v, bool)
    }
    timing = msg.get("server_timing")
    if not stages and isinstance(timing, dict) and isinstance(timing.get("infer_ms"), int | float):
        stages["inference"] = float(timing["infer_ms"]) / 1e3
    server_s = sum(stages.values())
    stages["transport"] = max(0.0, rtt - server_s)
    stages["round_trip"] = rtt
    compute = ext.get("compute_s", stages.get("inference"))
    compute_s = float(compute) if isinstance(compute, int | float) else 0.0
    chunk = msg.get("actions")
    error = None
    if not isinstance(chunk, np.ndarray):
        chunk, error = None, f"the server sent no 'actions' array: {type(chunk).__name__}"
    elif openpi:
        chunk = chunk[None]  # openpi's actions are one [H, A] chunk
    # times on this machine's clock: the call "ran" for the server's compute time up to now
    return InferenceResult(rid, chunk, error, t_recv - compute_s, t_recv, stages)


def spec_of(metadata: Mapping[str, Any]) -> PolicySpec:
    """The engine's PolicySpec from the handshake's policy metadata."""
    try:
        return PolicySpec(
            int(metadata["horizon"]),
            wire.action_space_from_json(metadata["action_space"]),
            bool(metadata["supports_rtc"]),
            bool(metadata.get("supports_prefix", False)),  # absent: a server before the field
        )
    except (KeyError, TypeError, ValueError) as e:
        raise wire.ProtocolError(f"the server's policy metadata is incomplete: {e}") from None
