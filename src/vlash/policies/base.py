"""The chunk-policy protocol the engine calls.

A policy maps a batched observation (images, task text, robot state under
``observation.state``) to an action chunk ``[B, H, A]``. The engine decides which state is
put under ``observation.state`` (current or rolled-forward); the policy never needs to know
which inference mode is running, except RTC, which also passes `RTCGuidance`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from vlash.core.action_space import ActionSpace

Observation = Mapping[str, Any]
"""Batched observation: arrays with a leading batch dim; ``task`` may be a list of strings."""


@dataclass(frozen=True)
class RTCGuidance:
    """What real-time chunking (Black et al.) needs to inpaint the frozen prefix.

    prev_actions: [B, H, A] the previous chunk's actions aligned to the new chunk's indices
        (index i = the action the robot will execute i ticks after this inference started);
        positions the previous chunk does not cover are zero and `num_valid` excludes them.
    num_valid: how many leading positions of `prev_actions` come from the previous chunk.
    delay: d, the actions that execute before the new chunk can take over (frozen prefix).
    execution_horizon: s, the actions executed from each chunk; weights vanish for i >= H - s.
    """

    prev_actions: np.ndarray
    num_valid: int
    delay: int
    execution_horizon: int


@runtime_checkable
class ChunkPolicy(Protocol):
    """Anything that predicts action chunks. `infer` may be called from a worker thread or
    process; it must not depend on which mode runs it."""

    @property
    def horizon(self) -> int:
        """H, the number of actions in a chunk."""
        ...

    @property
    def action_space(self) -> ActionSpace: ...

    @property
    def supports_rtc(self) -> bool: ...

    def infer(self, observation: Observation, rtc: RTCGuidance | None = None) -> np.ndarray:
        """Return a chunk [B, H, A] for a batched observation."""
        ...
