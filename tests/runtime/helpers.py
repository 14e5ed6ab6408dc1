"""Small deterministic robots and policies for pinning engine semantics."""

from __future__ import annotations

import os
import time

import numpy as np

from vlash.core import features
from vlash.core.action_space import ActionSpace


class CounterRobot:
    """1-D delta robot: state += action. Records every action it receives."""

    def __init__(self, num_envs=1, kind="delta", state_dim=1):
        self._space = ActionSpace.uniform(kind, state_dim)
        self._n = num_envs
        self.kind = kind
        self.reset()

    num_envs = property(lambda self: self._n)
    action_space = property(lambda self: self._space)

    def reset(self, seed=None):
        self.state = np.zeros((self._n, self._space.state_dim))
        self.sent = []
        self.events = 0

    def get_observation(self):
        return {features.STATE: self.state.copy()}

    def send_action(self, action):
        self.sent.append(np.array(action))
        self.state = self.state + action if self.kind == "delta" else np.array(action, dtype=float)

    def inject_event(self):
        self.events += 1


class EchoPolicy:
    """Chunk [B, H, A] whose actions encode (chunk number, index): 100*n + i, all dims.
    Records the state it was conditioned on and any RTC guidance."""

    def __init__(self, horizon=8, dim=1, kind="delta", supports_rtc=True):
        self._h, self._space, self._rtc = horizon, ActionSpace.uniform(kind, dim), supports_rtc
        self.calls = []

    horizon = property(lambda self: self._h)
    action_space = property(lambda self: self._space)
    supports_rtc = property(lambda self: self._rtc)

    def infer(self, observation, rtc=None):
        n = len(self.calls)
        self.calls.append((np.array(observation[features.STATE]), rtc))
        b = observation[features.STATE].shape[0]
        vals = 100.0 * n + np.arange(self._h)
        return np.broadcast_to(vals[None, :, None], (b, self._h, self._space.action_dim)).copy()


class UnitStepPolicy(EchoPolicy):
    """Every action is +1 (delta): state after k executed actions = k."""

    def infer(self, observation, rtc=None):
        super().infer(observation, rtc)
        b = observation[features.STATE].shape[0]
        return np.ones((b, self._h, self._space.action_dim))


class SleepyPolicy(EchoPolicy):
    """Sleeps `seconds` per call (stands in for real compute). Picklable factory too."""

    def __init__(self, seconds=0.0, horizon=8, **kw):
        super().__init__(horizon=horizon, **kw)
        self.seconds = seconds

    def __call__(self):
        return self

    def infer(self, observation, rtc=None):
        time.sleep(self.seconds)
        return super().infer(observation, rtc)


class BadPolicy(EchoPolicy):
    """Misbehaves on the `at`-th call: 'raise', 'nan', 'shape', 'exit' (kills its process)."""

    def __init__(self, what, at=0, **kw):
        super().__init__(**kw)
        self.what, self.at = what, at

    def __call__(self):
        return self

    def infer(self, observation, rtc=None):
        chunk = super().infer(observation, rtc)
        if len(self.calls) - 1 == self.at:
            if self.what == "raise":
                raise RuntimeError("policy exploded")
            if self.what == "nan":
                chunk[0, 3, 0] = np.nan
            if self.what == "shape":
                return chunk[:, :5]
            if self.what == "exit":
                os._exit(3)
            if self.what == "hang":
                time.sleep(60)
        return chunk


class FailingFactory:
    """A picklable factory whose policy cannot be built (e.g. missing weights)."""

    def __call__(self):
        raise FileNotFoundError("no weights at /nowhere")
