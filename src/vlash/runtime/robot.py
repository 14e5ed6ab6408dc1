"""The robot interface the engine drives.

Every robot is batched: a real robot is a batch of one (see `vlash.runtime.adapters`), a
simulator steps many environments in lockstep. Arrays have a leading batch dim B.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from vlash.core.action_space import ActionSpace


@runtime_checkable
class Robot(Protocol):
    @property
    def num_envs(self) -> int: ...

    @property
    def action_space(self) -> ActionSpace: ...

    def reset(self, seed: int | None = None) -> None: ...

    def get_observation(self) -> dict[str, Any]:
        """Batched observation; must contain ``observation.state`` [B, S]."""
        ...

    def send_action(self, action: np.ndarray) -> None:
        """Execute one action [B, A] (one control tick)."""
        ...


@runtime_checkable
class Episodic(Protocol):
    """Optional: robots whose episodes end (the engine stops when every env is done)."""

    def done(self) -> np.ndarray: ...


@runtime_checkable
class Eventful(Protocol):
    """Optional: robots that can inject an environment event (for reaction-latency metrics),
    e.g. a target that jumps. The engine calls it at configured ticks."""

    def inject_event(self) -> None: ...
