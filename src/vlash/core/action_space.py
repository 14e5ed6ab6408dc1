"""How actions relate to robot state, per dimension.

Everything that reasons about actions (roll-forward, quantization, holding still) asks this
one object, so a gripper that is commanded absolutely next to delta joints is described once.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

DimKind = Literal["delta", "absolute", "discrete", "effort"]
"""delta: the action (times its scale) is added to the state; absolute: the action (times its
scale) is the target state; discrete: an absolute command that must never be summed or
interpolated (e.g. gripper open/close); effort: a command that moves no state by itself (a
gripper effort or force): never summed, and a state dim mapped to it is kept by the roll-forward."""

_KINDS = ("delta", "absolute", "discrete", "effort")

PerDim = float | Sequence[float]
"""One value for every action dim, or one per dim."""


def _per_dim(name: str, value: PerDim | None, dim: int) -> tuple[float, ...] | None:
    if value is None:
        return None
    if isinstance(value, int | float):
        return (float(value),) * dim
    out = tuple(float(v) for v in value)
    if len(out) != dim:
        raise ValueError(f"{name} has {len(out)} entries, expected action_dim={dim}")
    return out


@dataclass(frozen=True)
class ActionSpace:
    """Per-dimension action semantics and the state<-action dimension map.

    kinds: one entry per action dimension.
    state_dim: number of robot-state dimensions.
    state_source: one entry per state dimension: the action dimension that drives it, or
        None when no action moves it (its value is kept during roll-forward).
    scale, low, high, hold: the units (below); None is the unit-less default (scale 1, no
        bounds, the default hold), bit-identical to a space without them.

    The roll-forward of a delta dim is ``state + Σ scale · clip(a, low, high)`` (the env clips
    the action in its own units, then applies ``scale`` state units per action unit, as a
    gymnasium env with a clipped, scaled action does); of an absolute / discrete dim
    ``scale · clip(a_last, low, high)``.
    """

    kinds: tuple[DimKind, ...]
    state_dim: int
    state_source: tuple[int | None, ...]
    scale: tuple[float, ...] | None = None
    """Per action dim: state units per action unit. None: 1 for every dim."""
    low: tuple[float, ...] | None = None
    """Per action dim: the env clips the action to [low, high] (action units; -inf / inf for
    an open side). None: unbounded."""
    high: tuple[float, ...] | None = None
    hold: tuple[float | None, ...] | None = None
    """Per action dim: the action that holds still before any command was sent (warm-up), e.g.
    a gripper's neutral effort; for a delta dim the action sent at every hold. None (or a None
    entry): the default of `hold_action`."""
    gain: tuple[float, ...] | None = None
    """Per action dim: for an absolute dim, the fraction of the gap to its target the state
    closes per step (a position controller that lags: s += gain · (target - s)); 1 (and for
    other kinds, ignored): the target is reached in one step. None: 1 for every dim."""
    max_step: tuple[float, ...] | None = None
    """Per action dim: for an absolute dim, the most its state moves toward the target in one
    step (state units; a rate-limited servo, or LeRobot's ``max_relative_target`` clamping
    each goal to the present position ± this): s += clip(gain · (target - s), ±max_step).
    inf (and for other kinds, ignored): no limit. None: no limit on any dim."""

    def __post_init__(self) -> None:
        bad = [k for k in self.kinds if k not in _KINDS]
        if bad:
            raise ValueError(f"unknown action kinds {bad}; valid: {list(_KINDS)}")
        for name in ("scale", "low", "high", "hold", "gain", "max_step"):
            value = getattr(self, name)
            if value is not None and len(value) != self.action_dim:
                raise ValueError(
                    f"{name} has {len(value)} entries, expected action_dim={self.action_dim}"
                )
        if self.gain is not None and not all(0 < v <= 1 for v in self.gain):
            raise ValueError(f"gain must be in (0, 1], got {list(self.gain)}")
        if self.max_step is not None and not all(v > 0 for v in self.max_step):
            raise ValueError(f"max_step must be > 0 (inf: no limit), got {list(self.max_step)}")
        if self.scale is not None and not all(math.isfinite(v) and v != 0 for v in self.scale):
            raise ValueError(f"scale must be finite and non-zero, got {list(self.scale)}")
        if (
            self.low is not None
            and self.high is not None
            and any(lo > hi for lo, hi in zip(self.low, self.high, strict=True))
        ):
            raise ValueError(f"low {list(self.low)} exceeds high {list(self.high)}")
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
        effort: tuple[int, ...] = (),
        scale: PerDim | None = None,
        low: PerDim | None = None,
        high: PerDim | None = None,
        hold: Sequence[float | None] | None = None,
        gain: PerDim | None = None,
        max_step: PerDim | None = None,
    ) -> ActionSpace:
        """Identity state<->action map (state dim i driven by action dim i); `discrete` and
        `effort` dims override the kind (the state dim of an effort dim is driven by none).
        scale / low / high: one value for every dim or one per dim."""
        state_dim = dim if state_dim is None else state_dim
        kinds: tuple[DimKind, ...] = tuple(
            "effort" if i in effort else "discrete" if i in discrete else kind for i in range(dim)
        )
        source = tuple(i if i < dim and i not in effort else None for i in range(state_dim))
        return cls(kinds=kinds, state_dim=state_dim, state_source=source).with_units(
            scale=scale, low=low, high=high, hold=hold, gain=gain, max_step=max_step
        )

    def with_units(
        self,
        *,
        scale: PerDim | None = None,
        low: PerDim | None = None,
        high: PerDim | None = None,
        hold: Sequence[float | None] | None = None,
        gain: PerDim | None = None,
        max_step: PerDim | None = None,
    ) -> ActionSpace:
        """This space with the given units replaced (the others kept)."""
        dim = self.action_dim
        changes: dict[str, object] = {}
        named = (("scale", scale), ("low", low), ("high", high), ("gain", gain))
        for name, value in (*named, ("max_step", max_step)):
            if value is not None:
                changes[name] = _per_dim(name, value, dim)
        if hold is not None:
            changes["hold"] = tuple(None if v is None else float(v) for v in hold)
        return dataclasses.replace(self, **changes) if changes else self  # type: ignore[arg-type]

    @classmethod
    def delta(cls, dim: int, **kw) -> ActionSpace:
        return cls.uniform("delta", dim, **kw)

    @classmethod
    def absolute(cls, dim: int, **kw) -> ActionSpace:
        return cls.uniform("absolute", dim, **kw)

    @cached_property
    def has_units(self) -> bool:
        """A scale or bounds are set (the roll-forward transforms the actions first)."""
        return self.scale is not None or self.low is not None or self.high is not None

    @cached_property
    def lags(self) -> bool:
        """An absolute dim has a gain below 1 or a finite max_step (the roll-forward then
        steps toward each target instead of taking the last one)."""
        gain = self.gain_or_one
        step = self.max_step_or_inf
        return any(
            k == "absolute" and (g < 1 or math.isfinite(m))
            for g, m, k in zip(gain, step, self.kinds, strict=True)
        )

    @cached_property
    def gain_or_one(self) -> tuple[float, ...]:
        return self.gain if self.gain is not None else (1.0,) * self.action_dim

    @cached_property
    def max_step_or_inf(self) -> tuple[float, ...]:
        return self.max_step if self.max_step is not None else (math.inf,) * self.action_dim

    def applied(self, actions: np.ndarray) -> np.ndarray:
        """What the env applies per action: ``scale · clip(a, low, high)``, in state units.
        actions: [..., A]. Without units, `actions` itself."""
        if not self.has_units:
            return actions
        out = np.asarray(actions, dtype=np.float64)
        if self.low is not None or self.high is not None:
            lo = -np.inf if self.low is None else np.asarray(self.low)
            hi = np.inf if self.high is None else np.asarray(self.high)
            out = np.clip(out, lo, hi)
        if self.scale is not None:
            out = out * np.asarray(self.scale)
        return out

    @cached_property
    def delta_mask(self) -> np.ndarray:
        return np.array([k == "delta" for k in self.kinds], dtype=bool)

    @cached_property
    def rollforward_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(state dims driven by delta actions, their action dims, state dims driven by
        absolute/discrete actions, their action dims): index arrays for a vectorized roll."""
        pairs = [(j, src) for j, src in enumerate(self.state_source) if src is not None]
        delta = [(j, s) for j, s in pairs if self.kinds[s] == "delta"]
        absolute = [(j, s) for j, s in pairs if self.kinds[s] in ("absolute", "discrete")]

        def split(ps):
            return (
                np.array([j for j, _ in ps], dtype=int),
                np.array([s for _, s in ps], dtype=int),
            )

        return (*split(delta), *split(absolute))

    @cached_property
    def identity_map(self) -> bool:
        """State dim i is driven by action dim i, for every dim, all of one kind."""
        same = self.is_delta or all(k in ("absolute", "discrete") for k in self.kinds)
        return same and self.state_source == tuple(range(self.action_dim))

    @cached_property
    def is_delta(self) -> bool:
        return bool(self.delta_mask.all())

    @cached_property
    def is_absolute(self) -> bool:
        return not self.delta_mask.any()

    def hold_action(
        self, state: np.ndarray, last_action: np.ndarray | None, *, at_state: bool = False
    ) -> np.ndarray:
        """The action that keeps the robot where it is: zero (or `hold`) for delta dims, the
        last command for the others; before any command, `hold` where given, else the current
        state (divided by the scale) for absolute / discrete dims and zero for effort dims.
        `at_state`: absolute / discrete dims that drive a state dim take the measured state
        even after a command (a real robot stopping where it is, not where it was sent).
        state: [B, S] -> [B, A]."""
        state = np.asarray(state)
        out = np.zeros(state.shape[:-1] + (self.action_dim,), dtype=np.float64)
        if last_action is not None:
            out[...] = last_action
            if at_state:
                for j, src in enumerate(self.state_source):
                    if src is not None and self.kinds[src] in ("absolute", "discrete"):
                        scale = 1.0 if self.scale is None else self.scale[src]
                        out[..., src] = state[..., j] / scale
        else:
            for j, src in enumerate(self.state_source):
                if src is not None and self.kinds[src] != "effort":
                    out[..., src] = state[..., j]
            if self.scale is not None:
                out /= np.asarray(self.scale)
        out[..., self.delta_mask] = 0.0
        if self.hold is not None:
            for i, v in enumerate(self.hold):
                if v is not None and (last_action is None or self.kinds[i] == "delta"):
                    out[..., i] = v
        return out
