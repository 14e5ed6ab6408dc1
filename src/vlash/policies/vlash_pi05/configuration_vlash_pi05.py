"""The config of ``vlash_pi05`` (see `vlash.policies.vlash_pi05`): pi0.5's, unchanged."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pi05.configuration_pi05 import PI05Config

TYPE = "vlash_pi05"


@PreTrainedConfig.register_subclass(TYPE)
@dataclass
class VlashPi05Config(PI05Config):
    """pi0.5's config; the type alone says the weights hold vlash's state projection."""
