"""`vlash serve --policy.path=... [--host=127.0.0.1] [--port=8765] [--policy.device=cuda]`.

Loads the checkpoint once and serves it on openpi's websocket policy protocol (WebSocket +
msgpack numpy arrays; a stock `openpi-client` `WebsocketClientPolicy` works unchanged, and
`vlash run --server` gets every mode through vlash's extension keys) with
`vlash.runtime.server.PolicyServer`, until SIGINT / SIGTERM. ``GET /healthz`` answers OK.
Binding anything but 127.0.0.1 needs a token (>= 16 bytes) in the environment variable
VLASH_SERVE_TOKEN: openpi clients send it as ``api_key``, vlash clients answer a challenge;
TLS with ``--tls_cert`` / ``--tls_key``.
"""

from __future__ import annotations

import logging
import os
import signal
import ssl
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from vlash.policies import serving
from vlash.runtime.interfaces import ChunkPolicy

log = logging.getLogger("vlash.serve")

TOKEN_ENV = "VLASH_SERVE_TOKEN"


@dataclass
class ServePolicyConfig:
    path: str = ""
    """A vlash checkpoint (a `vlash train` output / step / pretrained_model dir with vlash.json)
    or a LeRobot pretrained dir / hub id (served with `vlash run`'s default action space)."""
    device: str = "cpu"
    num_steps: int | None = None
    num_threads: int | None = None
    """torch intra-op threads (None: on CPU all cores but one)."""
    seed: int | None = None


def load(cfg: ServePolicyConfig) -> tuple[ChunkPolicy, dict[str, Any]]:
    """The policy (built once) and the metadata every client gets in the handshake."""
    return serving.load(
        cfg.path,
        device=cfg.device,
        num_steps=cfg.num_steps,
        num_threads=cfg.num_threads,
        seed=cfg.seed,
    )


@dataclass
class ServeConfig:
    """`vlash serve`: a policy on openpi's websocket policy protocol (WebSocket + msgpack): a
    stock openpi-client WebsocketClientPolicy(host, port, api_key=TOKEN) gets {'actions':
    [H, A]} per unbatched observation; vlash run --server=ws://HOST:PORT gets every mode (RTC,
    offsets, quantization). GET /healthz answers OK. Any bind but 127.0.0.1 needs
    VLASH_SERVE_TOKEN (>= 16 bytes)."""

    policy: ServePolicyConfig = field(default_factory=ServePolicyConfig)
    """The checkpoint served (--policy.path) and how it runs."""
    host: str = "127.0.0.1"
    """Any other address (other loopback ones and ::1 too) needs VLASH_SERVE_TOKEN set (and a
    firewall rule: see docs/remote.md)."""
    port: int = 8765
    """0: a free port (printed at start-up)."""
    tls_cert: str | None = None
    """A PEM certificate: serve wss:// (with --tls_key)."""
    tls_key: str | None = None
    """The PEM private key of --tls_cert."""
    max_message_mb: float = 32.0
    """A larger message is refused (the connection closed) before it is decoded."""
    max_clients: int = 64
    """Open sessions; when full, one idle for 30 s is evicted for a new client."""
    max_batch: int = 8
    """Observations per request (an openpi client sends one)."""
    max_image_pixels: int = 1920 * 1200
    """Per camera frame (a JPEG's size is read from its header, before decoding)."""
    idle_timeout_s: float = 300.0
    """A session with no message for this long is closed."""
    message_timeout_s: float = 10.0
    """A message, once its first bytes arrived, must arrive whole within this long."""
    obs_map: dict[str, str] | None = None
    """openpi clients: their observation key -> the policy's (default: prompt -> task,
    observation/<cam> -> observation.images.<cam>, observation/state -> observation.state)."""


def ssl_context(cert: str | None, key: str | None) -> ssl.SSLContext | None:
    if cert is None and key is None:
        return None
    if cert is None or key is None:
        raise ValueError("TLS needs both --tls_cert and --tls_key")
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    ctx.load_cert_chain(cert, key)
    return ctx


def main(argv: Sequence[str] | None = None) -> int:
    from vlash.cli_args import parse
    from vlash.runtime.server import PolicyServer, ServeLimits

    if not logging.getLogger().handlers:
        logging.basicConfig(
            level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
        )
    cfg = parse(ServeConfig, argv, prog="vlash serve")
    token = os.environ.get(TOKEN_ENV) or None
    try:
        ctx = ssl_context(cfg.tls_cert, cfg.tls_key)
        policy, meta = load(cfg.policy)
        server = PolicyServer(
            policy,
            meta,
            host=cfg.host,
            port=cfg.port,
            token=token,
            ssl_context=ctx,
            limits=ServeLimits(
                max_clients=cfg.max_clients,
                max_message_bytes=int(cfg.max_message_mb * 1024 * 1024),
                max_batch=cfg.max_batch,
                max_image_pixels=cfg.max_image_pixels,
                idle_timeout_s=cfg.idle_timeout_s,
                message_timeout_s=cfg.message_timeout_s,
            ),
            obs_map=cfg.obs_map,
        ).start()
    except (ValueError, FileNotFoundError, OSError) as e:
        print(f"vlash serve: error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(
        f"vlash serve: {meta['policy_type']} (H={meta['horizon']}) on {cfg.host}:{server.port}"
        f"{' (TLS)' if ctx else ''}{' (token required)' if token else ''}; openpi websocket "
        "protocol",
        flush=True,
    )
    try:
        while not stop.wait(0.5):
            pass
    finally:
        server.stop()
        s = server.stats
        print(
            f"vlash serve: stopped; sessions {s.sessions_opened}, requests {s.requests}, "
            f"replies {s.replies}, error replies {s.error_replies}, refused {s.refused_connections}",
            flush=True,
        )
    return 0
