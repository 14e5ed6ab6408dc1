"""Ctrl-C during `vlash run`, as LeRobot's `ProcessSignalHandler` does it: the first
SIGINT / SIGTERM asks for a clean stop (hold, then disconnect); a second one exits at once
(SystemExit, so the hold and disconnect in the `finally` blocks still run)."""

from __future__ import annotations

import contextlib
import logging
import signal
from collections.abc import Callable, Iterator
from types import FrameType

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_on_signals(on_first: Callable[[str], None]) -> Iterator[None]:
    """Within the block, the first signal calls `on_first(name)`, the second raises
    SystemExit(1). The previous handlers are restored on exit (main thread only)."""
    count = 0

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal count
        count += 1
        name = signal.Signals(signum).name
        if count == 1:
            log.warning("%s: stopping (hold, then disconnect); again to exit at once", name)
            on_first(name)
        else:
            log.warning("%s again: exiting now", name)
            raise SystemExit(1)

    previous = {}
    try:
        for sig in SIGNALS:
            previous[sig] = signal.signal(sig, handler)
    except ValueError:  # not the main thread: no handlers, Ctrl-C behaves as usual
        previous.clear()
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
