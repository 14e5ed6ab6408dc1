"""``--display_data``: observations and actions streamed to rerun, as LeRobot does. rerun is
an optional extra (``pip install 'vlash[rerun]'``), imported only when asked for."""

from __future__ import annotations

from typing import Any

import numpy as np

from vlash.core import features


class DisplayUnavailableError(RuntimeError):
    """--display_data was asked for and rerun is not installed."""


class RerunDisplay:
    def __init__(self, state_names: list[str], action_names: list[str], session: str = "vlash_run"):
        try:
            import rerun as rr
        except ImportError:
            raise DisplayUnavailableError(
                "--display_data needs rerun, which is not installed: pip install 'vlash[rerun]'"
            ) from None
        self.rr = rr
        self.state_names = state_names
        self.action_names = action_names
        rr.init(session, spawn=True)

    def log(self, observation: dict[str, Any], action: np.ndarray | None) -> None:
        rr = self.rr
        state = observation.get(features.STATE)
        if state is not None:
            for name, v in zip(self.state_names, np.asarray(state)[0], strict=False):
                rr.log(f"observation/{name}", rr.Scalars(float(v)))
        for key, value in observation.items():
            if key.startswith(features.IMAGES_PREFIX):
                rr.log(key, rr.Image(np.asarray(value)[0]))
        if action is not None:
            for name, v in zip(self.action_names, np.asarray(action)[0], strict=False):
                rr.log(f"action/{name}", rr.Scalars(float(v)))
