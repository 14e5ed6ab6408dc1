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
    persist: int = 10
    """A dim above `threshold` but below `loud` is reported when the median of its per-check
    errors (rms error / rms motion of each chunk) over the window, once it holds at least this
    many checks, is above `threshold`: an arm accelerating from rest, or one move the servo
    could not finish, is a few outlying checks (the servo lags its first commands); a missing
    gain or a flipped sign errs on most of them. 1: the pooled error from `min_checks` on."""
    loud: float = 10.0
    """A dim whose pooled error is this far above (units off by an order of magnitude, raw
    unscaled actions summed: 10-1000) is reported from `min_checks` on, without waiting."""
    motion_floor: float = 1.0
    """A window in which the arm barely moves (holding a pose, the servo's noise larger than
    the motion) is judged against this fraction of the run's rms motion instead of its own:
    its error is small next to what the arm does (`vlash.bench.monitor`: without it a
    calibrated servo at Δ = 1 was reported in 14-17 % of sessions). 0: its own motion."""
    strict: bool = False
    """Stop the run (`RollForwardError`) instead of only warning."""
    atol: float = 1e-6
    """Added to the rms motion (state units), so a still robot predicted still is not judged."""
    dims: tuple[int, ...] | None = None
    """State dims to judge. None: those an action drives (delta / absolute / discrete); an
    undriven dim is kept by the roll-forward, so its error is its motion by design."""

    def __post_init__(self) -> None:
        if self.threshold <= 0 or self.window < 1 or self.min_checks < 1 or self.persist < 1:
            raise ValueError("monitor threshold must be > 0, window, min_checks and persist >= 1")
        if self.loud < self.threshold:
            raise ValueError(f"monitor loud ({self.loud}) must be >= threshold ({self.threshold})")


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


def per_check_median(
    checks: list[RollForwardCheck], atol: float, floor: np.ndarray | float = 0.0
) -> np.ndarray | None:
    """Per state dim, the median over `checks` of each one's relative error
    (`rollforward_relative_error` of that check alone; None: no check with an active env)."""
    ratios = [r for c in checks if (r := rollforward_relative_error([c], atol, floor)) is not None]
    return np.median(np.stack(ratios), axis=0) if ratios else None


class RollForwardMonitor:
    """Checks each rolled-forward chunk at the tick it was predicted for; writes the checks
    (and the first warning) into `timeline`."""

    def __init__(
        self, config: MonitorConfig, space: ActionSpace, timeline: Timeline, quiet: bool = False
    ):
        """quiet: record the warning in the timeline without logging it (replays)."""
        self.config = config
        self.quiet = quiet
        self.timeline = timeline
        timeline.rollforward_dims = judged_dims(space, config.dims)
        self._due: dict[int, list[tuple[int, int, np.ndarray, np.ndarray]]] = {}
        self._motion_sq: np.ndarray | None = None
        """Per dim, the sum of squared motions over every check so far (and their count):
        the run's typical motion, the `motion_floor`'s scale."""
        self._motion_n = 0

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

    def replay(self, checks: list[RollForwardCheck]) -> str | None:
        """Judge recorded checks in order as if they were observed live (e.g. another
        config on the same run, `vlash.bench.monitor`); returns the warning, None if silent."""
        for check in checks:
            self.timeline.rollforward_checks.append(check)
            self._judge(check.tick)
        return self.timeline.rollforward_warning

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

    def _judge(self, tick: int) -> None:
        cfg = self.config
        everything = self.timeline.rollforward_checks
        newest = everything[-1] if everything else None
        if newest is not None and newest.active.any():
            sq = np.sum(newest.motion[newest.active] ** 2, axis=0)
            self._motion_sq = sq if self._motion_sq is None else self._motion_sq + sq
            self._motion_n += int(newest.active.sum())
        checks = everything[-cfg.window :]
        dims = self.timeline.rollforward_dims
        if self._motion_sq is None or not dims or len(everything) < cfg.min_checks:
            return
        floor = cfg.motion_floor * np.sqrt(self._motion_sq / self._motion_n)
        live = [c for c in checks if c.active.any()]
        rel = rollforward_relative_error(live, cfg.atol, floor)
        if rel is None:
            return
        median = per_check_median(live, cfg.atol, floor) if len(live) >= cfg.persist else None
        bad = [
            (j, float(rel[j]))
            for j in dims
            if rel[j] > cfg.loud
            or (cfg.persist == 1 and rel[j] > cfg.threshold)
            or (median is not None and median[j] > cfg.threshold and rel[j] > cfg.threshold)
        ]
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
            if not self.quiet:
                log.warning(msg)
        if cfg.strict:
            raise RollForwardError(msg)
