"""How actions relate to robot state, per dimension.

Everything that reasons about actions (roll-forward, quantization, holding still) asks this
one object, so a gripper that is commanded absolutely next to delta joints is described once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

DimKind = Literal["delta", "absolute", "discrete"]
"""delta: the action is added to the state; absolute: the action is the target state;
discrete: an absolute command that must never be summed or interpolated (e.g. gripper open/close)."""

_KINDS = ("delta", "absolute", "discrete")


@dataclass(frozen=True)
class ActionSpace:
    """Per-dimension action semantics and the state<-action dimension map.

    kinds: one entry per action dimension.
    state_dim: number of robot-state dimensions.
    state_source: one entry per state dimension: the action dimension that drives it, or
        None when no action moves it (its value is kept during roll-forward).
    """

    kinds: tuple[DimKind, ...]
    state_dim: int
    state_source: tuple[int | None, ...]

    def __post_init__(self) -> None:
        bad = [k for k in self.kinds if k not in _KINDS]
        if bad:
            raise ValueError(f"unknown action kinds {bad}; valid: {list(_KINDS)}")
        if len(self.state_source) != self.state_dim:
            raise ValueError(
                f"state_source has {len(self.state_source)} entries, expected state_dim={self.state_dim}"
            )
        for j, src in enumerate(self.state_source):
            if src is not None and not 0 <= src < self.action_dim:
                raise ValueError(
                    f"state dim {j} maps to action dim {src}, outside [0, {self.action_dim})"
                )

    @property
    def action_dim(self) -> int:
        return len(self.kinds)

    @classmethod
    def uniform(
        cls,
        kind: DimKind,
        dim: int,
        *,
        state_dim: int | None = None,
        discrete: tuple[int, ...] = (),
    ) -> ActionSpace:
        """Identity state<->action map (state dim i driven by action dim i); `discrete` dims override."""
        state_dim = dim if state_dim is None else state_dim
        kinds = tuple("discrete" if i in discrete else kind for i in range(dim))
        source = tuple(i if i < dim else None for i in range(state_dim))
        return cls(kinds=kinds, state_dim=state_dim, state_source=source)

    @classmethod
    def delta(cls, dim: int, **kw) -> ActionSpace:
        return cls.uniform("delta", dim, **kw)

    @classmethod
    def absolute(cls, dim: int, **kw) -> ActionSpace:
        return cls.uniform("absolute", dim, **kw)

    @cached_property
    def delta_mask(self) -> np.ndarray:
        return np.array([k == "delta" for k in self.kinds], dtype=bool)

    @cached_property
    def rollforward_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(state dims driven by delta actions, their action dims, state dims driven by
        absolute/discrete actions, their action dims): index arrays for a vectorized roll."""
        pairs = [(j, src) for j, src in enumerate(self.state_source) if src is not None]
        delta = [(j, s) for j, s in pairs if self.kinds[s] == "delta"]
        absolute = [(j, s) for j, s in pairs if self.kinds[s] != "delta"]

        def split(ps):
            return (
                np.array([j for j, _ in ps], dtype=int),
                np.array([s for _, s in ps], dtype=int),
            )

        return (*split(delta), *split(absolute))

    @cached_property
    def identity_map(self) -> bool:
        """State dim i is driven by action dim i, for every dim, all of one kind."""
        same = self.is_delta or all(k != "delta" for k in self.kinds)
        return same and self.state_source == tuple(range(self.action_dim))

    @cached_property
    def is_delta(self) -> bool:
        return bool(self.delta_mask.all())

    @cached_property
    def is_absolute(self) -> bool:
        return not self.delta_mask.any()

    def hold_action(self, state: np.ndarray, last_action: np.ndarray | None) -> np.ndarray:
        """The action that keeps the robot where it is: zero for delta dims, the last command
        (or the current state, before any command) for absolute dims. state: [B, S] -> [B, A]."""
        state = np.asarray(state)
        out = np.zeros(state.shape[:-1] + (self.action_dim,), dtype=np.float64)
        if last_action is not None:
            out[...] = last_action
        else:
            for j, src in enumerate(self.state_source):
                if src is not None:
                    out[..., src] = state[..., j]
        out[..., self.delta_mask] = 0.0
        return out
