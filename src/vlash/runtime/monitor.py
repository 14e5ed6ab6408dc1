"""The roll-forward monitor: a wrong roll-forward is loud, not silent.

VLASH conditions each chunk on the state the robot will be in when the chunk takes over
(the current state rolled forward over the pending actions). That prediction can be checked:
at the tick it was made for, the robot reports the state it actually reached. The monitor
keeps the error per state dimension (in the timeline and its metrics) and warns (with
`strict`, stops the run) when the error is large relative to how far the state moved, e.g.
actions summed in the wrong units. On a real robot it doubles as a calibration check.

    tick:     t0 (request, state s0)   ...   t0 + n (the chunk takes over)
    predicted: rollforward(s0, a_t0..a_t0+n-1)    reported: s(t0 + n)
    error = reported - predicted;  motion = reported - s0 (the error of not rolling forward)
    relative error per dim = rms(error) / rms(motion) over the last `window` chunks
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from vlash.core.action_space import ActionSpace
from vlash.runtime.errors import RuntimeFault
from vlash.runtime.timeline import RollForwardCheck, Timeline, rollforward_relative_error

log = logging.getLogger(__name__)


class RollForwardError(RuntimeFault):
    """The roll-forward monitor (strict) found the rolled-forward state far from the robot's."""


@dataclass(frozen=True)
class MonitorConfig:
    enabled: bool = True
    threshold: float = 1.0
    """Warn when a judged dim's relative error (rms error / rms motion) exceeds this: 0 is a
    perfect roll-forward, 1 as wrong as none, so the default flags a roll-forward that harms.
    Actions summed in the wrong units go far above (100x scale: ~99; wrong sign: ~2); a
    PD-tracked absolute target lags (LeRobot's PushT: ~1.7 at Δ=1, 0.5 at Δ=4 under
    step targets, `vlash.core.calibrate`); a calibrated delta space stays near 0."""
    window: int = 20
    """Judge over the last N checked chunks."""
    min_checks: int = 3
    """No verdict before this many chunks were checked."""
    strict: bool = False
    """Stop the run (`RollForwardError`) instead of only warning."""
    atol: float = 1e-6
    """Added to the rms motion (state units), so a still robot predicted still is not judged."""
    dims: tuple[int, ...] | None = None
    """State dims to judge. None: those an action drives (delta / absolute / discrete); an
    undriven dim is kept by the roll-forward, so its error is its motion by design."""

    def __post_init__(self) -> None:
        if self.threshold <= 0 or self.window < 1 or self.min_checks < 1:
            raise ValueError("monitor threshold must be > 0, window and min_checks >= 1")


def judged_dims(space: ActionSpace, dims: tuple[int, ...] | None) -> tuple[int, ...]:
    if dims is not None:
        bad = [d for d in dims if not 0 <= d < space.state_dim]
        if bad:
            raise ValueError(f"monitor dims {bad} outside [0, {space.state_dim})")
        return tuple(dims)
    return tuple(
        j
        for j, src in enumerate(space.state_source)
        if src is not None and space.kinds[src] != "effort"
    )


class RollForwardMonitor:
    """Checks each rolled-forward chunk at the tick it was predicted for; writes the checks
    (and the first warning) into `timeline`."""

    def __init__(self, config: MonitorConfig, space: ActionSpace, timeline: Timeline):
        self.config = config
        self.timeline = timeline
        timeline.rollforward_dims = judged_dims(space, config.dims)
        self._due: dict[int, list[tuple[int, int, np.ndarray, np.ndarray]]] = {}

    def expect(
        self,
        request_id: int,
        tick: int,
        pending: int,
        predicted: np.ndarray,
        observed: np.ndarray,
    ) -> None:
        """An inference started at `tick`, conditioned on `predicted` ([B, S]) = the state
        `observed` at `tick` rolled forward over `pending` actions."""
        if not self.config.enabled or pending <= 0:
            return
        self._due.setdefault(tick + pending, []).append(
            (request_id, tick, np.array(predicted, dtype=np.float64), np.array(observed))
        )

    def due(self, tick: int) -> bool:
        """A rolled-forward state predicts the robot's state at `tick`."""
        return tick in self._due

    def observe(self, tick: int, state: np.ndarray, active: np.ndarray | None = None) -> None:
        """The state the robot reported at `tick` ([B, S]); `active`: [B] envs still running."""
        due = self._due.pop(tick, None)
        if not due:
            return
        mask = np.ones(state.shape[0], dtype=bool) if active is None else np.asarray(active)
        for request_id, start, predicted, observed in due:
            self.timeline.rollforward_checks.append(
                RollForwardCheck(
                    request_id=request_id,
                    start_tick=start,
                    tick=tick,
                    error=state - predicted,
                    motion=state - observed,
                    active=mask.copy(),
                )
            )
        self._judge(tick)

    def relative_error(self) -> np.ndarray | None:
        """Per state dim over the last `window` checks (see the module docstring)."""
        checks = self.timeline.rollforward_checks[-self.config.window :]
        return rollforward_relative_error(checks, self.config.atol)

    def _judge(self, tick: int) -> None:
        cfg = self.config
        if len(self.timeline.rollforward_checks) < cfg.min_checks:
            return
        rel = self.relative_error()
        dims = self.timeline.rollforward_dims
        if rel is None or not dims:
            return
        bad = [(j, float(rel[j])) for j in dims if rel[j] > cfg.threshold]
        if not bad:
            return
        worst = ", ".join(f"dim {j}: {v:.2f}" for j, v in bad)
        msg = (
            f"roll-forward off at tick {tick}: rms error / rms motion of the rolled-forward "
            f"state over the last {min(cfg.window, len(self.timeline.rollforward_checks))} "
            f"chunks is {worst} (threshold {cfg.threshold}; 1 = as wrong as no roll-forward). "
            "Check the action space's kinds, scale and bounds (state units per action unit, "
            "the env's clipping) and, for absolute targets a controller lags, its gain; or "
            "pass a state estimator (FunctionRollForward). vlash.core.calibrate fits them "
            "from data."
        )
        if self.timeline.rollforward_warning is None:
            self.timeline.rollforward_warning = msg
            log.warning(msg)
        if cfg.strict:
            raise RollForwardError(msg)
