"""Action quantization: group q consecutive actions into one macro-action.

Executing the macro-actions moves the robot along the same trajectory in ~H/q ticks.
The chunk is treated as a trajectory sampled at integer times 0..H and re-sampled at times
q, 2q, ... (capped at H), with linear interpolation for non-integer q:

- delta dims: the cumulative displacement P(τ) is interpolated and each macro-action is
  P(τ_{i+1}) - P(τ_i); for integer q this is the plain sum of the group, and in every case
  the macro-actions add up to the chunk's total, so the end state is preserved.
- absolute dims: the commanded position X(τ) (X(k) = a_{k-1}) is interpolated; for integer
  q this is the group's last action.
- discrete and effort dims (e.g. a gripper command) are never summed nor interpolated:
  they take the last action fully inside the group.

With action bounds (`ActionSpace.low/high`, the env's clip) each delta action is clipped
before summing, as the env would have clipped it; a macro-action that then leaves the
bounds cannot be executed in one tick (the env would clip it and the robot would fall
short of the chunk's path), so it is refused with a ValueError naming q and the dim.
"""

from __future__ import annotations

import math

import numpy as np

from vlash.core.action_space import ActionSpace


def num_macro_actions(horizon: int, q: float) -> int:
    """Macro-actions produced from a chunk of `horizon` actions (last group may be partial)."""
    _check_q(q)
    return math.ceil(horizon / q - 1e-9)


def _check_q(q: float) -> None:
    if not (math.isfinite(q) and q >= 1.0):
        raise ValueError(f"quantization factor q must be a finite number >= 1, got {q}")


def macro_times(horizon: int, q: float) -> np.ndarray:
    """End times τ_1..τ_M of the macro-actions, in units of original actions."""
    m = num_macro_actions(horizon, q)
    return np.minimum(np.arange(1, m + 1) * q, horizon)


def quantize(chunk: np.ndarray, q: float, space: ActionSpace) -> np.ndarray:
    """[..., H, A] -> [..., ceil(H/q), A]. q = 1 returns the chunk unchanged."""
    _check_q(q)
    chunk = np.asarray(chunk, dtype=np.float64)
    if chunk.ndim < 2 or chunk.shape[-1] != space.action_dim:
        raise ValueError(f"chunk must be [..., H, {space.action_dim}], got shape {chunk.shape}")
    if q == 1.0:
        return chunk.copy()
    horizon = chunk.shape[-2]
    tau = macro_times(horizon, q)  # [M]
    lo = np.floor(tau).astype(int)
    frac = tau - lo
    hi = np.minimum(lo + 1, horizon)

    out = np.empty(chunk.shape[:-2] + (len(tau), chunk.shape[-1]), dtype=np.float64)
    # Cumulative displacement P(0..H) for delta dims (each action as the env applies it).
    steps = _clip(chunk, space)
    zeros = np.zeros(chunk.shape[:-2] + (1, chunk.shape[-1]))
    cum = np.concatenate([zeros, np.cumsum(steps, axis=-2)], axis=-2)
    p = cum[..., lo, :] * (1 - frac)[:, None] + cum[..., hi, :] * frac[:, None]
    p_prev = np.concatenate([zeros, p[..., :-1, :]], axis=-2)
    delta = p - p_prev

    # Commanded position X(k) = a_{k-1}, k >= 1 (tau >= 1 since q >= 1).
    x_lo = chunk[..., lo - 1, :]
    x_hi = chunk[..., hi - 1, :]
    absolute = x_lo * (1 - frac)[:, None] + x_hi * frac[:, None]

    for i, kind in enumerate(space.kinds):
        if kind == "delta":
            out[..., i] = delta[..., i]
        elif kind == "absolute":
            out[..., i] = absolute[..., i]
        else:
            out[..., i] = x_lo[..., i]
    _check_bounds(out, q, space)
    return out


def _clip(chunk: np.ndarray, space: ActionSpace) -> np.ndarray:
    if space.low is None and space.high is None:
        return chunk
    lo = -np.inf if space.low is None else np.asarray(space.low, dtype=np.float64)
    hi = np.inf if space.high is None else np.asarray(space.high, dtype=np.float64)
    return np.clip(chunk, lo, hi)


def _check_bounds(macro: np.ndarray, q: float, space: ActionSpace) -> None:
    for name, bound, outside in (
        ("low", space.low, lambda x, b: x < b - 1e-9 * max(1.0, abs(b))),
        ("high", space.high, lambda x, b: x > b + 1e-9 * max(1.0, abs(b))),
    ):
        if bound is None:
            continue
        for i, kind in enumerate(space.kinds):
            if kind == "delta" and np.any(outside(macro[..., i], bound[i])):
                worst = macro[..., i].min() if name == "low" else macro[..., i].max()
                raise ValueError(
                    f"quantization q={q:g} makes a macro-action of delta dim {i} reach "
                    f"{worst:.4g}, beyond the env's clip {name}={bound[i]:g}: the robot cannot "
                    "move that far in one tick; use a smaller q"
                )


def dequantize(macro: np.ndarray, q: float, space: ActionSpace, horizon: int) -> np.ndarray:
    """Macro-actions back to the policy's own action steps: [..., n, A] (n macro-actions,
    the first starting at policy time 0) -> [..., m, A] with m = min(horizon, floor(n q)).

    The inverse of `quantize` on the trajectory: absolute dims are the commanded position
    X(τ) re-sampled at τ = 1..m (linear between the macro-actions' end times; before the
    first one, X is unknown and the first macro-action is held), delta dims the increments
    of the cumulative displacement P(τ) re-sampled the same way (a macro-action's motion
    spread evenly over its q steps; exact for integer q), discrete and effort dims the
    macro-action whose interval holds τ. Used to hand RTC the previous chunk's pending
    macro-actions in the policy's step space (`Engine`), where its frozen prefix lives.
    """
    _check_q(q)
    macro = np.asarray(macro, dtype=np.float64)
    if macro.ndim < 2 or macro.shape[-1] != space.action_dim:
        raise ValueError(f"macro must be [..., n, {space.action_dim}], got shape {macro.shape}")
    n = macro.shape[-2]
    m = min(horizon, math.floor(n * q + 1e-9))
    if q == 1.0:
        return macro[..., :m, :].copy()
    ends = np.minimum(np.arange(1, n + 1) * q, horizon)  # τ_1..τ_n, as `macro_times`
    times = np.arange(1, m + 1, dtype=np.float64)
    # linear interpolation is linear in the values: one weight matrix serves every env
    absolute = _interp_weights(times, ends) @ macro  # X(τ) at τ = 1..m
    cum = np.cumsum(macro, axis=-2)
    zeros = np.zeros(macro.shape[:-2] + (1, macro.shape[-1]))
    p = _interp_weights(np.r_[0.0, times], np.r_[0.0, ends]) @ np.concatenate([zeros, cum], -2)
    delta = np.diff(p, axis=-2)  # increments of P(τ)
    cover = np.minimum(np.ceil(times / q - 1e-9).astype(int) - 1, n - 1)  # macro holding τ
    held = macro[..., cover, :]
    kinds = np.asarray(space.kinds)
    return np.where(kinds == "delta", delta, np.where(kinds == "absolute", absolute, held))


def _interp_weights(x: np.ndarray, xp: np.ndarray) -> np.ndarray:
    """[len(x), len(xp)]: W @ fp = np.interp(x, xp, fp) for every fp (clamped at the ends)."""
    return np.stack([np.interp(x, xp, e) for e in np.eye(len(xp))], axis=1)
