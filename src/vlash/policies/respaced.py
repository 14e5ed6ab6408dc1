"""A chunk policy run under another action space than its checkpoint's: the same chunks, with
the units the engine rolls forward, clips and holds with replaced (`vlash eval
--action_space`), e.g. a scale calibrated after training (`vlash.core.calibrate`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlash.core.action_space import ActionSpace
from vlash.runtime.interfaces import ChunkPolicy, Observation, RTCGuidance, StagedChunkPolicy

FIELDS = ("kinds", "state_source", "scale", "low", "high", "hold", "gain", "max_step")


def override(space: ActionSpace, changes: Mapping[str, Any]) -> ActionSpace:
    """`space` with the fields in `changes` replaced (lists become tuples); an unknown field,
    or a value the space refuses (wrong length, unknown kind), is a ValueError."""
    unknown = sorted(set(changes) - set(FIELDS))
    if unknown:
        raise ValueError(f"action space: unknown field(s) {unknown}; valid: {list(FIELDS)}")
    values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()}
    try:
        return dataclasses.replace(space, **values)
    except (TypeError, ValueError) as e:
        raise ValueError(f"action space override {dict(changes)}: {e}") from None


@dataclass(frozen=True)
class WithActionSpace:
    """`policy` as it is, but `action_space` is `space` (same action and state dims)."""

    policy: ChunkPolicy
    space: ActionSpace

    def __post_init__(self) -> None:
        old = self.policy.action_space
        if (self.space.action_dim, self.space.state_dim) != (old.action_dim, old.state_dim):
            raise ValueError(
                f"the override has {self.space.action_dim} action / {self.space.state_dim} "
                f"state dims, the policy {old.action_dim} / {old.state_dim}"
            )

    @property
    def horizon(self) -> int:
        return self.policy.horizon

    @property
    def action_space(self) -> ActionSpace:
        return self.space

    @property
    def supports_rtc(self) -> bool:
        return self.policy.supports_rtc

    @property
    def supports_prefix(self) -> bool:
        return bool(getattr(self.policy, "supports_prefix", False))

    @property
    def generator(self) -> Any:  # the per-point reseeding of evaluations reaches the policy
        return getattr(self.policy, "generator", None)

    def infer(self, observation: Observation, rtc: RTCGuidance | None = None) -> np.ndarray:
        return self.policy.infer(observation, rtc)

    def infer_staged(
        self, observation: Observation, rtc: RTCGuidance | None = None
    ) -> tuple[np.ndarray, Mapping[str, float]]:
        if isinstance(self.policy, StagedChunkPolicy):
            return self.policy.infer_staged(observation, rtc)
        return self.policy.infer(observation, rtc), {}
