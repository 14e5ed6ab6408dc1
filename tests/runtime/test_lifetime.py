"""No orphans: a killed parent takes its inference process and its subprocesses with it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.procs import alive as _alive

ROOT = Path(__file__).resolve().parents[2]

WORKER_PARENT = """
import functools, time
from tests.runtime.helpers import EchoPolicy
from vlash.runtime.workers import ProcessWorker
if __name__ == "__main__":
    worker = ProcessWorker(functools.partial(EchoPolicy), num_threads=None)
    print(worker.pid, flush=True)
    time.sleep(120)
"""

POPEN_PARENT = """
import subprocess, sys, time
from vlash.runtime.lifetime import kill_with_parent
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"],
                         preexec_fn=kill_with_parent)
print(child.pid, flush=True)
time.sleep(120)
"""


def _child_outlives_a_killed_parent(script: str) -> bool:
    """Start `script` (it prints its child's pid), SIGKILL it, and report whether the
    child is still running 5 s later (the child is killed here either way)."""
    parent = subprocess.Popen(
        [sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": f"{ROOT}:{ROOT / 'src'}"},
    )  # fmt: skip
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    assert _alive(child)
    parent.kill()
    parent.wait(10)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(child):
        time.sleep(0.1)
    survived = _alive(child)
    if survived:
        os.kill(child, signal.SIGKILL)
    return survived


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_a_killed_parent_takes_its_inference_process_within_5_s():
    assert not _child_outlives_a_killed_parent(WORKER_PARENT)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_parent_takes_its_popen_children_within_5_s():
    assert not _child_outlives_a_killed_parent(POPEN_PARENT)
