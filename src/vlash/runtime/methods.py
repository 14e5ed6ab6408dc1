"""The asynchronous-inference methods every sweep compares: one registry.

A method is an engine mode (when inference starts, which state it is conditioned on, where
its chunk lands: `vlash.runtime.modes`) plus what it runs with: the checkpoint variant it
needs (`plain` / `offsets` / `rtc_train` / `offsets_rtc_train`), how the policy uses RTC
guidance, VLASH's roll-forward estimator, and whether A2C2's per-tick correction head runs
on top (`vlash.policies.a2c2`, trained on that base checkpoint for that mode). The sweeps
(`vlash bench delays`, `vlash bench manipulation`, `vlash eval`) read their methods here;
adding one is one entry below.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from vlash.core.rtc import RTCMask
from vlash.runtime.modes import RTC_TIMING_MODES, ModeName

Estimator = Literal["analytic", "simulator", "lag", "fitted"]
"""VLASH's roll-forward: analytic (the action space's rules), simulator (a copy of the task
stepped through the pending actions), lag (servos that close a fraction of the gap per tick:
`vlash.bench.manipulation`), fitted (the action space with the gains and scales
`vlash.core.calibrate` fits from the task's expert demos: `vlash.bench.delays`)."""


@dataclass(frozen=True)
class Method:
    mode: ModeName
    """engine mode"""
    variant: str
    """checkpoint variant (vlash.bench.delays_train.VARIANTS)"""
    rtc_method: str = "guided"
    """how the policy uses RTC guidance (rtc mode only): guided | bid"""
    rtc_mask: RTCMask = "soft"
    """RTC's prefix weights (rtc mode only): soft (PI's ramp) | hard (1 on the prefix only)"""
    estimator: Estimator = "analytic"
    """VLASH's roll-forward (vlash and vlash_rtc_train modes)"""
    corrector: bool = False
    """A2C2's correction head runs every tick on top of the mode (trained for this mode on
    this method's base checkpoint)."""

    @property
    def label(self) -> str:
        """The results rows' `variant`: rtc_soft / rtc_hard / bid, vlash_analytic /
        vlash_simulator; the engine mode otherwise; `+a2c2` with the correction head."""
        if self.mode == "rtc":
            base = "bid" if self.rtc_method == "bid" else f"rtc_{self.rtc_mask}"
        elif self.mode == "vlash":
            base = f"vlash_{self.estimator}"
        elif self.mode == "vlash_rtc_train" and self.estimator != "analytic":
            base = f"vlash_rtc_train_{self.estimator}"
        else:
            base = self.mode
        return f"{base}+a2c2" if self.corrector else base

    @property
    def rolls_forward(self) -> bool:
        return self.mode in ("vlash", "vlash_rtc_train")

    def max_execution_horizon(self, delay: int, horizon: int) -> int:
        """Largest K this method can run at delay Δ: naive/rtc execute indices Δ..Δ+K-1."""
        return horizon - delay if self.mode in RTC_TIMING_MODES else horizon

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "label": self.label}


METHODS: dict[str, Method] = {
    "sync": Method("sync", "plain"),
    "naive": Method("naive", "plain"),
    "rtc": Method("rtc", "plain", "guided"),
    "bid": Method("rtc", "plain", "bid"),
    "vlash": Method("vlash", "offsets"),
    "vlash_no_offsets": Method("vlash", "plain"),
    "rtc_hard": Method("rtc", "plain", "guided", rtc_mask="hard"),
    "vlash_simulator": Method("vlash", "offsets", estimator="simulator"),
    "rtc_train": Method("rtc_train", "rtc_train"),
    "vlash_rtc_train": Method("vlash_rtc_train", "offsets_rtc_train"),
    # the simulator roll-forward for the ablation and the combination: on the dynamics suite
    # the analytic sum of delta commands is not where a servo with inertia ends up
    "vlash_simulator_no_offsets": Method("vlash", "plain", estimator="simulator"),
    "vlash_rtc_train_simulator": Method(
        "vlash_rtc_train", "offsets_rtc_train", estimator="simulator"
    ),
    # A2C2 (Sendai et al. 2025) on naive timing, as in its paper, and the combinations no
    # published study has: on VLASH's rolled-forward chunks and on training-time RTC's
    "a2c2": Method("naive", "plain", corrector=True),
    "vlash_a2c2": Method("vlash", "offsets", corrector=True),
    "rtc_train_a2c2": Method("rtc_train", "rtc_train", corrector=True),
    "vlash_lag": Method("vlash", "offsets", estimator="lag"),
    # the calibrated roll-forward a user gets from `vlash calibrate` (a servo's fitted gain on
    # absolute targets, fitted scales on deltas), on both checkpoints
    "vlash_fitted": Method("vlash", "offsets", estimator="fitted"),
    "vlash_fitted_no_offsets": Method("vlash", "plain", estimator="fitted"),
}
"""name -> method. `vlash_lag` needs a servo-gain model (the manipulation suite only)."""


def method(name: str, valid: tuple[str, ...] | None = None) -> Method:
    """The method called `name`; ValueError listing the valid names (`valid`: a sweep's
    subset, default every method)."""
    names = tuple(METHODS) if valid is None else valid
    if name not in names:
        raise ValueError(f"unknown method {name!r}; valid methods: {list(names)}")
    return METHODS[name]


def describe(names: tuple[str, ...] | list[str]) -> str:
    """One line per method for a --help text: name, mode, checkpoint, extras."""
    lines = []
    for n in names:
        m = METHODS[n]
        extra = [
            x
            for x, on in (
                (f"rtc {m.rtc_method}/{m.rtc_mask}", m.mode == "rtc"),
                (f"roll-forward {m.estimator}", m.rolls_forward),
                ("+ A2C2 head", m.corrector),
            )
            if on
        ]
        lines.append(
            f"{n}: mode {m.mode}, {m.variant} checkpoint" + "".join(f", {e}" for e in extra)
        )
    return "; ".join(lines)
