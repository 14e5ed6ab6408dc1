"""Roll-forward calibration: pick the state estimator with numbers, not by hope.

From recorded episodes (a dataset's observation.state / action, or a short rollout's
``timeline.state_array()`` / ``action_array()``), fit the scale of every delta action dim
(state change per action unit, after the space's clipping) and report how well each
estimator predicts the state Δ steps ahead, per state dim:

    none       s_t (no roll-forward: what naive async conditions on)
    sum        s_t + Σ a (unit-less delta: the raw sum)
    space      the given action space's roll-forward (its kinds, scale and bounds)
    fitted     the same with the fitted scales (delta dims) and gains (absolute dims that
               lag: s += gain · (target - s) per step)
    last       the last pending action as the state (absolute targets)

The number is the monitor's (`vlash.runtime.monitor`): rms error / rms motion over Δ steps;
0 is exact, 1 is as wrong as no roll-forward. Alignment: ``states[t]`` is observed before
``actions[t]`` is applied, ``states[t + 1]`` after (LeRobotDataset's and the timeline's).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vlash.core.action_space import ActionSpace, DimKind
from vlash.core.rollforward import rollforward

ESTIMATORS = ("none", "sum", "space", "fitted", "last")


@dataclass(frozen=True)
class Calibration:
    fitted: ActionSpace
    """The given space with the fitted scale on its delta dims."""
    scale: tuple[float, ...]
    """Per action dim: the fitted scale (delta dims; the given one, or 1, elsewhere)."""
    gain: tuple[float, ...] = ()
    """Per action dim: the fitted gain (absolute dims that lag; 1 elsewhere)."""
    hold: tuple[float | None, ...] = ()
    """Per action dim: an effort dim's hold value (the median of each episode's first
    command: the gripper's pose at rest, sent before any chunk); None elsewhere."""
    errors: dict[int, dict[str, list[float]]] = field(default_factory=dict)
    """Δ -> estimator -> per state dim relative error (nan where the dim never moved)."""
    dims: tuple[int, ...] = ()
    """The state dims an action drives (the ones judged)."""

    def best(self, delay: int) -> str:
        """The estimator with the smallest mean relative error over the driven dims at Δ."""
        errs = self.errors[delay]

        def score(name: str) -> float:
            vals = [errs[name][j] for j in self.dims]
            return float(np.nanmean(vals)) if vals else float("inf")

        return min(errs, key=score)

    def rows(self) -> list[dict[str, object]]:
        """One row per (Δ, estimator): the mean relative error over the driven dims."""
        out: list[dict[str, object]] = []
        for d, errs in self.errors.items():
            for name, per_dim in errs.items():
                vals = [per_dim[j] for j in self.dims]
                mean = float(np.nanmean(vals)) if vals else float("nan")
                out.append({"delay": d, "estimator": name, "rel_error": mean})
        return out


def _episodes(x: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    if isinstance(x, np.ndarray) and x.ndim == 2:
        return [np.asarray(x, dtype=np.float64)]
    return [np.asarray(e, dtype=np.float64) for e in x]


def fit_scale(
    states: np.ndarray | Sequence[np.ndarray],
    actions: np.ndarray | Sequence[np.ndarray],
    space: ActionSpace,
) -> tuple[float, ...]:
    """Least-squares scale per delta action dim: s_{t+1} - s_t ≈ scale · clip(a_t)."""
    S, A = _episodes(states), _episodes(actions)
    base = space.scale or (1.0,) * space.action_dim
    unit = ActionSpace(
        space.kinds, space.state_dim, space.state_source, low=space.low, high=space.high
    )
    num = np.zeros(space.action_dim)
    den = np.zeros(space.action_dim)
    for s, a in zip(S, A, strict=True):
        if len(s) < 2:
            continue
        u = unit.applied(a[:-1])
        ds = np.diff(s, axis=0)
        for j, src in enumerate(space.state_source):
            if src is not None and space.kinds[src] == "delta":
                num[src] += float(ds[:, j] @ u[:, src])
                den[src] += float(u[:, src] @ u[:, src])
    return tuple(
        float(num[i] / den[i])
        if space.kinds[i] == "delta" and den[i] > 0 and num[i] != 0
        else base[i]
        for i in range(space.action_dim)
    )


def fit_gain(
    states: np.ndarray | Sequence[np.ndarray],
    actions: np.ndarray | Sequence[np.ndarray],
    space: ActionSpace,
) -> tuple[float, ...]:
    """Least-squares gain per absolute action dim: s_{t+1} - s_t ≈ gain · (target_t - s_t),
    target = scale · clip(a), clipped to (0, 1]; 1 for the other dims (or no signal)."""
    S, A = _episodes(states), _episodes(actions)
    num = np.zeros(space.action_dim)
    den = np.zeros(space.action_dim)
    for s, a in zip(S, A, strict=True):
        if len(s) < 2:
            continue
        u = space.applied(a[:-1])
        ds = np.diff(s, axis=0)
        for j, src in enumerate(space.state_source):
            if src is not None and space.kinds[src] == "absolute":
                gap = u[:, src] - s[:-1, j]
                num[src] += float(ds[:, j] @ gap)
                den[src] += float(gap @ gap)
    return tuple(
        float(min(1.0, num[i] / den[i])) if den[i] > 0 and num[i] > 0 else 1.0
        for i in range(space.action_dim)
    )


def calibrate(
    states: np.ndarray | Sequence[np.ndarray],
    actions: np.ndarray | Sequence[np.ndarray],
    space: ActionSpace,
    delays: Sequence[int] = (1, 2, 4),
    known_scale: Sequence[float | None] | None = None,
) -> Calibration:
    """Fit the delta scales and compare the estimators at each Δ (see the module docstring).
    states / actions: one episode [T, S] / [T, A], or a list of them. known_scale: per
    action dim, a scale the user knows (kept, not fitted; None: fit it)."""
    S, A = _episodes(states), _episodes(actions)
    if len(S) != len(A):
        raise ValueError(f"{len(S)} state episodes, {len(A)} action episodes")
    for s, a in zip(S, A, strict=True):
        if s.shape[-1] != space.state_dim or a.shape[-1] != space.action_dim or len(s) != len(a):
            raise ValueError(
                f"an episode has states {s.shape} and actions {a.shape}; expected [T, "
                f"{space.state_dim}] and [T, {space.action_dim}]"
            )
    scale = fit_scale(S, A, space)
    if known_scale is not None:
        if len(known_scale) != space.action_dim:
            raise ValueError(
                f"known_scale has {len(known_scale)} entries, the actions have {space.action_dim}"
            )
        scale = tuple(f if k is None else float(k) for k, f in zip(known_scale, scale, strict=True))
    hold = tuple(
        float(np.median([a[0, i] for a in A if len(a)])) if k == "effort" else None
        for i, k in enumerate(space.kinds)
    )
    fitted = space.with_units(scale=scale)
    gain = fit_gain(S, A, fitted)
    if any(g < 1 for g in gain):
        fitted = fitted.with_units(gain=gain)
    unitless = ActionSpace(space.kinds, space.state_dim, space.state_source)
    dims = tuple(
        j
        for j, src in enumerate(space.state_source)
        if src is not None and space.kinds[src] != "effort"
    )
    errors: dict[int, dict[str, list[float]]] = {}
    for d in delays:
        if d < 1:
            raise ValueError(f"delays must be >= 1, got {d}")
        preds: dict[str, list[np.ndarray]] = {k: [] for k in ESTIMATORS}
        truth: list[np.ndarray] = []
        start: list[np.ndarray] = []
        for s, a in zip(S, A, strict=True):
            n = len(s) - d
            if n <= 0:
                continue
            s0 = s[:n]
            windows = np.stack([a[t : t + d] for t in range(n)])  # [n, d, A]
            truth.append(s[d:])
            start.append(s0)
            preds["none"].append(s0)
            preds["sum"].append(rollforward(s0, windows, _as_kind(unitless, "delta")))
            preds["space"].append(rollforward(s0, windows, space))
            preds["fitted"].append(rollforward(s0, windows, fitted))
            preds["last"].append(rollforward(s0, windows, _as_kind(unitless, "absolute")))
        if not truth:
            raise ValueError(f"no episode is longer than Δ={d}")
        y, y0 = np.concatenate(truth), np.concatenate(start)
        motion = np.sqrt(np.mean((y - y0) ** 2, axis=0))
        errors[d] = {}
        for name, p in preds.items():
            rms = np.sqrt(np.mean((y - np.concatenate(p)) ** 2, axis=0))
            rel = np.where(motion > 1e-12, rms / np.maximum(motion, 1e-12), np.nan)
            errors[d][name] = [float(v) for v in rel]
    return Calibration(fitted=fitted, scale=scale, gain=gain, hold=hold, errors=errors, dims=dims)


def _as_kind(space: ActionSpace, kind: DimKind) -> ActionSpace:
    """Every dim that drives a state of `kind`, unit-less (effort dims kept)."""
    kinds: tuple[DimKind, ...] = tuple(kind if k != "effort" else k for k in space.kinds)
    return ActionSpace(kinds, space.state_dim, space.state_source)
