"""Child processes that do not outlive their parent.

A sweep's pool worker or `vlash run`'s inference process blocks on a queue; when its parent
is killed (SIGKILL, an OOM kill, a CI timeout) nothing would ever wake it, and it would keep
a core busy or hold memory for good. Two guards, both set up in the child:

- Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the kernel kills the child when the parent
  dies. For a ``subprocess.Popen`` child, `kill_with_parent` as ``preexec_fn`` sets it before
  ``exec`` (it survives ``exec``).
- every platform: a daemon thread that exits the process within a second of its parent
  changing (re-parented to init or a subreaper).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time

POLL_S = 1.0
"""How often the watcher thread checks its parent."""


def _pdeathsig() -> None:
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):  # the watcher still covers it
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG


def die_with_parent(parent: int) -> None:
    """Call first thing in a child: exit when `parent` (its pid, passed in by the parent:
    it may be gone already by the time this runs) is no longer this process's parent."""
    if os.getppid() != parent:
        os._exit(1)
    _pdeathsig()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def kill_with_parent() -> None:
    """``preexec_fn`` of a ``subprocess.Popen`` child: SIGKILL when the parent dies (Linux;
    a no-op elsewhere). Runs in the forked child before ``exec``: no threads, no imports.
    Linux ties the signal to the parent *thread*: start the child from a thread that lives
    as long as the child should (a helper thread that returns kills its children)."""
    _pdeathsig()
