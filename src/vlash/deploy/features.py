"""Moved to `vlash.policies.features` (below both `vlash run` and `vlash serve`, which share
it); re-exported here for `vlash run` and its callers."""

from __future__ import annotations

from vlash.policies.features import (
    VLA_TYPES,
    FeatureMismatchError,
    PolicyFeatures,
    RobotFeatures,
    check,
    mismatches,
    policy_features,
    read_config,
)

__all__ = [
    "VLA_TYPES",
    "FeatureMismatchError",
    "PolicyFeatures",
    "RobotFeatures",
    "check",
    "mismatches",
    "policy_features",
    "read_config",
]
