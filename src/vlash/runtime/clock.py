"""Two clocks drive the same engine code.

SimClock: no sleeping; inference takes exactly Δ control steps (the worker decides when a
result is released), so timelines are deterministic and can be batched over many envs.
WallClock: ticks at a fixed rate in real time; inference latency is whatever it is.
"""

from __future__ import annotations

import time


class SimClock:
    real_time = False

    def __init__(self, fps: float = 50.0):
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.period_s = 1.0 / fps
        self.overruns = 0

    def start(self) -> None:
        pass

    def wait_tick(self, tick: int) -> float:
        """Block until `tick` is due; return its time in seconds since start."""
        return tick * self.period_s


class WallClock:
    """Fixed-rate ticks: sleep to ~1 ms before the deadline, then yield-spin to it.

    A tick that starts more than one period late is counted as an overrun and the schedule is
    re-based instead of firing a burst of catch-up ticks (which would execute actions faster
    than the robot's control rate).
    """

    real_time = True

    def __init__(self, fps: float = 50.0, spin_s: float = 0.001):
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.period_s = 1.0 / fps
        self.spin_s = spin_s
        self.overruns = 0
        self._t0 = 0.0
        self._shift = 0.0

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._shift = 0.0
        self.overruns = 0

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
