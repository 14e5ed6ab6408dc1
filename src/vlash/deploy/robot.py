"""The engine's view of the robot during `vlash run`: a `LeRobotRobot` plus what a
deployment needs around it, so the engine stays the same as in simulation.

- stop: `request_stop()` (first Ctrl-C) or the duration makes `done()` True; the engine
  ends after that tick.
- hold: while a camera is out for longer than the configured frame reuse, every action is
  replaced by the hold action (the robot stays where it is), counted in `held_ticks`.
- dry run: actions are logged and counted, never sent.
- `finish()`, always called: the hold action, optionally the way back to the initial
  position, then disconnect (each step attempted even if the previous one failed).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from vlash.core import features
from vlash.core.action_space import ActionSpace
from vlash.runtime.adapters import LeRobotRobot

log = logging.getLogger(__name__)


class DeployRobot:
    """Robot + Episodic for the engine, around a connected `LeRobotRobot`."""

    def __init__(
        self,
        inner: LeRobotRobot,
        *,
        dry_run: bool = False,
        duration_s: float = 0.0,
        keep_keys: Sequence[str] | None = None,
        on_tick: Callable[[dict[str, Any], np.ndarray | None], None] | None = None,
        t0: float | None = None,
    ):
        self.inner = inner
        self.dry_run = dry_run
        self.duration_s = duration_s
        self.keep_keys = None if keep_keys is None else set(keep_keys)
        """Observation keys handed on (cameras the policy does not read are left out)."""
        self.on_tick = on_tick
        self.t0 = time.perf_counter() if t0 is None else t0
        self.started_s: float | None = None
        self.first_action_s: float | None = None
        """Seconds from t0 to the first action sent (or, in a dry run, that would be)."""
        self.stop_reason: str | None = None
        self.last_state: np.ndarray | None = None
        self.last_observation: dict[str, Any] = {}
        self.last_sent: np.ndarray | None = None
        self.initial_state: np.ndarray | None = None
        self.actions = 0
        """Actions the engine produced (sent, or logged in a dry run)."""
        self.held_ticks = 0
        self.final_action: np.ndarray | None = None

    # ---- Robot protocol -------------------------------------------------------------
    @property
    def num_envs(self) -> int:
        return 1

    @property
    def action_space(self) -> ActionSpace:
        return self.inner.action_space

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)
        self.started_s = time.perf_counter()

    def get_observation(self) -> dict[str, Any]:
        obs = self.inner.get_observation()
        self.last_state = np.asarray(obs[features.STATE], dtype=np.float64)
        if self.initial_state is None:
            self.initial_state = self.last_state.copy()
        if self.keep_keys is not None:
            obs = {
                k: v
                for k, v in obs.items()
                if not k.startswith(features.IMAGES_PREFIX) or k in self.keep_keys
            }
        self.last_observation = obs
        return obs

    def send_action(self, action: np.ndarray) -> None:
        action = np.asarray(action, dtype=np.float64)
        if not self.inner.cameras_ok and self.last_state is not None:
            action = self.action_space.hold_action(self.last_state, self.last_sent, at_state=True)
            self.held_ticks += 1
        if self.first_action_s is None:
            self.first_action_s = time.perf_counter() - self.t0
        self.actions += 1
        if self.on_tick is not None:
            self.on_tick(self.last_observation, action)
        if self.dry_run:
            log.debug("dry run: would send %s", self.inner.targets(action))
        else:
            self.inner.send_action(action)
        self.last_sent = action

    def done(self) -> np.ndarray:
        elapsed = 0.0 if self.started_s is None else time.perf_counter() - self.started_s
        if self.stop_reason is None and 0 < self.duration_s <= elapsed:
            self.stop_reason = "duration"
        return np.array([self.stop_reason is not None])

    # ---- stopping -------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason

    def finish(
        self, *, return_to_initial: bool = False, fps: float = 30.0, duration_s: float = 3.0
    ) -> None:
        """Hold (unless a dry run), optionally go back to the initial position, disconnect."""
        robot = self.inner.robot
        try:
            if not self.dry_run and robot.is_connected:
                state = self.last_state
                try:
                    state = self.inner.get_observation()[features.STATE]
                except Exception as e:  # the hold is still sent, from the last state read
                    log.warning("could not read the robot before the hold: %s", e)
                if state is not None:
                    hold = self.action_space.hold_action(state, self.last_sent, at_state=True)
                    self.inner.send_action(hold)
                    self.final_action = hold
                    if return_to_initial and self.initial_state is not None:
                        self._return(hold, fps, duration_s)
        finally:
            if robot.is_connected:
                robot.disconnect()

    def _return(self, start: np.ndarray, fps: float, duration_s: float) -> None:
        """Interpolate from the hold to the initial position (dims that track a state)."""
        assert self.initial_state is not None
        target = self.action_space.hold_action(self.initial_state, start, at_state=True)
        steps = max(1, int(duration_s * fps))
        for i in range(1, steps + 1):
            a = start + (target - start) * (i / steps)
            self.inner.send_action(a)
            self.final_action = a
            time.sleep(1.0 / fps)
