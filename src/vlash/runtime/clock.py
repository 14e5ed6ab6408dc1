"""Two clocks drive the same engine code.

SimClock: no sleeping; inference takes exactly Δ control steps (the worker decides when a
result is released), so timelines are deterministic and can be batched over many envs.
WallClock: ticks at a fixed rate in real time; inference latency is whatever it is.
"""

from __future__ import annotations

import logging
import os
import time

log = logging.getLogger(__name__)


class SimClock:
    real_time = False

    def __init__(self, fps: float = 50.0):
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.period_s = 1.0 / fps
        self.overruns = 0

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def wait_tick(self, tick: int) -> float:
        """Block until `tick` is due; return its time in seconds since start."""
        return tick * self.period_s


class WallClock:
    """Fixed-rate ticks: sleep to ~1 ms before the deadline, then yield-spin to it.

    A tick that starts more than one period late is counted as an overrun and the schedule is
    re-based instead of firing a burst of catch-up ticks (which would execute actions faster
    than the robot's control rate).

    realtime=True runs the control thread under SCHED_FIFO (Linux, needs root or
    CAP_SYS_NICE) for the duration of the run, like a real-time robot controller: no other
    normal process can preempt it between ticks. Pair it with a worker pinned to another
    core. Without the permission it logs a warning and runs with normal priority.
    """

    real_time = True

    def __init__(
        self, fps: float = 50.0, spin_s: float = 0.001, realtime: bool = False, priority: int = 10
    ):
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.period_s = 1.0 / fps
        self.spin_s = spin_s
        self.realtime = realtime
        self.priority = priority
        self.realtime_active = False
        self.realtime_used = False
        """True once a run has had SCHED_FIFO (stays True after stop)."""
        self.overruns = 0
        self._t0 = 0.0
        self._shift = 0.0
        self._saved: tuple[int, int] | None = None

    def start(self) -> None:
        if self.realtime and not self.realtime_active:
            self._enter_realtime()
        self._t0 = time.perf_counter()
        self._shift = 0.0
        self.overruns = 0

    def _enter_realtime(self) -> None:
        if not hasattr(os, "sched_setscheduler"):
            log.warning("realtime clock requested, but this OS has no sched_setscheduler")
            return
        try:
            saved = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        except (PermissionError, OSError) as e:
            log.warning("realtime clock requested, but SCHED_FIFO was refused (%s)", e)
            return
        self._saved = saved
        self.realtime_active = self.realtime_used = True

    def stop(self) -> None:
        """Restore the control thread's scheduling policy."""
        if self._saved is not None:
            policy, prio = self._saved
            os.sched_setscheduler(0, policy, os.sched_param(prio))
            self._saved = None
        self.realtime_active = False

    def wait_tick(self, tick: int) -> float:
        deadline = self._t0 + self._shift + tick * self.period_s
        now = time.perf_counter()
        if now - deadline > self.period_s:
            self.overruns += 1
            self._shift += now - deadline
            return now - self._t0
        remaining = deadline - now
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.perf_counter() < deadline:
            time.sleep(0)  # yields the GIL to a thread worker while spinning
        return time.perf_counter() - self._t0
