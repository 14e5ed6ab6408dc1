"""vlash's LeRobot policy types, registered on import (LeRobot's plugin discovery imports
this): ``vlash_pi05``, pi0.5 with VLASH's state projection (`vlash.policies.vlash_pi05`).
LeRobot finds the policy class from the config's module by its naming convention."""

from vlash.policies.vlash_pi05.configuration_vlash_pi05 import VlashPi05Config

__all__ = ["VlashPi05Config"]
