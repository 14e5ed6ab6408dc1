"""Choosing the trained offset from a measured inference latency.

A policy fine-tuned with offsets δ ∈ {0..Δmax} is conditioned, at deployment, on the state
δ control steps ahead, where δ is the smallest trained offset covering the measured delay.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class OffsetChoice:
    delay_steps: int
    """Measured latency in control steps, rounded up (Δ)."""
    offset: int
    """The trained offset to condition on (smallest trained offset >= Δ, or the largest one)."""
    in_range: bool
    """False when Δ exceeds every trained offset: the policy runs outside its training range."""

    def report(self) -> str:
        if self.in_range:
            return f"latency = {self.delay_steps} steps -> offset {self.offset}"
        return (
            f"latency = {self.delay_steps} control steps exceeds the largest trained offset "
            f"{self.offset}: the rolled-forward state is {self.delay_steps - self.offset} steps short; "
            "fine-tune with a larger max offset, lower the control rate, or speed up inference"
        )


class OffsetOutOfRangeError(ValueError):
    pass


def delay_steps(latency_s: float, control_period_s: float) -> int:
    """Control steps elapsed while an inference of `latency_s` seconds runs (ceil)."""
    if not (control_period_s > 0 and math.isfinite(control_period_s)):
        raise ValueError(f"control period must be positive and finite, got {control_period_s}")
    if not (latency_s >= 0 and math.isfinite(latency_s)):
        raise ValueError(f"latency must be non-negative and finite, got {latency_s}")
    # The tolerance keeps 0.04 s / 0.02 s at 2 steps despite float rounding.
    return max(0, math.ceil(latency_s / control_period_s - 1e-9))


def select_offset(
    latency_s: float,
    control_period_s: float,
    trained_offsets: Sequence[int],
    *,
    strict: bool = False,
) -> OffsetChoice:
    """The smallest trained offset >= the measured delay in steps.

    When the delay exceeds the trained range, returns the largest offset with in_range=False
    (strict=False) or raises OffsetOutOfRangeError with the report (strict=True).
    """
    return select_offset_steps(
        delay_steps(latency_s, control_period_s), trained_offsets, strict=strict
    )


def select_offset_steps(
    delay: int, trained_offsets: Sequence[int], *, strict: bool = False
) -> OffsetChoice:
    """`select_offset` for a delay already measured in control steps."""
    if not trained_offsets:
        raise ValueError("trained_offsets is empty")
    offsets = sorted(set(int(o) for o in trained_offsets))
    if offsets[0] < 0:
        raise ValueError(f"offsets must be >= 0, got {offsets}")
    if delay < 0:
        raise ValueError(f"delay must be >= 0 steps, got {delay}")
    d = int(delay)
    for o in offsets:
        if o >= d:
            return OffsetChoice(delay_steps=d, offset=o, in_range=True)
    choice = OffsetChoice(delay_steps=d, offset=offsets[-1], in_range=False)
    if strict:
        raise OffsetOutOfRangeError(choice.report())
    return choice
