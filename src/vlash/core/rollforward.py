"""Execution-time state estimation: the paper's future-state awareness.

While the next chunk is inferred, the robot still executes the actions pending from the
current chunk. Those actions are known, so the state at which the new chunk starts
executing is too: for delta dims it is the current state plus the pending deltas, for
absolute dims it is the last pending command. State dims that no action drives are kept.
Actions are first put in state units by the action space (``scale · clip(a, low, high)``);
an absolute dim with a gain below 1 or a max_step approaches its targets step by step (a
lagging or rate-limited controller).

    tick:     t        t+1       ...   t+Δ
    robot:    s_t -a_t-> s_t+1 -a_t+1-> ... s_t+Δ   <- the new chunk starts here
    policy sees (o_t, rollforward(s_t, a_t..a_t+Δ-1))
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np

from vlash.core.action_space import ActionSpace


def rollforward(state: np.ndarray, pending: np.ndarray, space: ActionSpace) -> np.ndarray:
    """Estimate the state after executing `pending` from `state`.

    state: [..., S]; pending: [..., n, A] with n >= 0 (n = 0 returns `state` unchanged).
    """
    state = np.asarray(state, dtype=np.float64)
    pending = np.asarray(pending, dtype=np.float64)
    if state.shape[-1] != space.state_dim:
        raise ValueError(
            f"state has {state.shape[-1]} dims, the action space expects {space.state_dim}"
        )
    if pending.ndim < 2 or pending.shape[-1] != space.action_dim:
        raise ValueError(
            f"pending actions must be [..., n, {space.action_dim}], got shape {pending.shape}"
        )
    out = state.copy()
    if pending.shape[-2] == 0:
        return out
    pending = space.applied(pending)
    if space.identity_map and not space.lags:  # the common case, without fancy indexing
        return state + pending.sum(axis=-2) if space.is_delta else pending[..., -1, :].copy()
    d_state, d_src, a_state, a_src = space.rollforward_index
    out[..., d_state] = state[..., d_state] + pending[..., :, d_src].sum(axis=-2)
    out[..., a_state] = pending[..., -1, a_src]
    if space.lags:
        absolute = np.array([space.kinds[i] == "absolute" for i in a_src], dtype=bool)
        gain = np.where(absolute, np.asarray(space.gain_or_one)[a_src], 1.0)
        step = np.where(absolute, np.asarray(space.max_step_or_inf)[a_src], np.inf)
        lag = (gain < 1) | np.isfinite(step)
        gain, step = gain[lag], step[lag]
        s = state[..., a_state[lag]]
        for k in range(pending.shape[-2]):  # s += clip(gain (target - s), ±max_step)
            s = s + np.clip(gain * (pending[..., k, a_src[lag]] - s), -step, step)
        out[..., a_state[lag]] = s
    return out


class StateEstimator(Protocol):
    """Maps (current state, pending actions, observation) to the execution-time state.

    The default rolls the actions forward (`ActionRollForward`); a user function can step a
    simulator copy instead (the paper's Kinetix variant) or apply a learned dynamics model.
    """

    def __call__(
        self, state: np.ndarray, pending: np.ndarray, observation: Mapping[str, Any]
    ) -> np.ndarray: ...


class ActionRollForward:
    """Roll the state forward under the pending actions, per `ActionSpace` rules."""

    def __init__(self, space: ActionSpace):
        self.space = space

    def __call__(self, state, pending, observation=None) -> np.ndarray:
        return rollforward(state, pending, self.space)


class FunctionRollForward:
    """Wrap a user function `fn(state, pending, observation) -> state` and check its output.

    Pass it as the engine's ``estimator=`` when the action space's units cannot express the
    robot's response (a learned dynamics model, a simulator copy). The roll-forward monitor
    (`vlash.runtime.monitor`) checks it at run time like the default one.
    """

    def __init__(self, fn: Callable[[np.ndarray, np.ndarray, Mapping[str, Any]], np.ndarray]):
        self.fn = fn

    def __call__(self, state, pending, observation) -> np.ndarray:
        out = np.asarray(self.fn(state, pending, observation), dtype=np.float64)
        if out.shape != np.shape(state):
            raise ValueError(
                f"roll-forward function returned shape {out.shape}, expected {np.shape(state)}"
            )
        if not np.isfinite(out).all():
            raise ValueError("roll-forward function returned a non-finite state")
        return out
