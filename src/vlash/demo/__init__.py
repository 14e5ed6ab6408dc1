"""`vlash demo`: the four inference modes side by side, no hardware, no download.

vlash demo [--key=value ...]            the shipped flow checkpoints on a dynamic task
                                        (`vlash.demo.flow`)
vlash demo scripted [--key=value ...]   a scripted chunk policy on a 2-joint reacher
                                        (`vlash.demo.scripted`)
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Literal

from vlash.cli_args import option
from vlash.runtime.modes import MODES, PREFIX_MODES, ModeName

ClockName = Literal["wall", "sim"]
"""wall: real background inference; sim: inference takes exactly `sim_delay` ticks."""
DemoWorker = Literal["process", "thread"]
"""Where inference runs under the wall clock."""
# named, not inline: draccus drops the help text of a field whose annotation has quotes


@dataclasses.dataclass
class DemoConfig:
    """What both demos share: the modes side by side, the clock, where inference runs."""

    modes: list[ModeName] = option(
        [m for m in MODES if m not in PREFIX_MODES],
        help="modes run side by side (the prefix modes need a policy trained with "
        "training-time RTC)",
    )
    clock: ClockName = "wall"
    """wall: real background inference; sim: inference takes exactly `sim_delay` ticks."""
    worker: DemoWorker = "process"
    """Where inference runs under the wall clock."""

    def __post_init__(self) -> None:
        check_choices(self)


def check_choices(cfg: Any) -> None:
    """Every field of the dataclass `cfg` typed `Literal[...]` (or a list of one) holds one of
    its choices; otherwise a ValueError names the field and lists the valid choices."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        hint, value = hints[f.name], getattr(cfg, f.name)
        if typing.get_origin(hint) is list:
            (item,) = typing.get_args(hint)
            if typing.get_origin(item) is Literal:
                valid = list(typing.get_args(item))
                bad = [v for v in value if v not in valid]
                if bad:
                    raise ValueError(f"unknown {f.name} {bad}; valid: {valid}")
        elif typing.get_origin(hint) is Literal and value not in typing.get_args(hint):
            raise ValueError(f"unknown {f.name} {value!r}; valid: {list(typing.get_args(hint))}")
