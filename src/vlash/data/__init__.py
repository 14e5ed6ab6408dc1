"""Datasets for VLASH fine-tuning: offset samples over LeRobot datasets and in-memory trajectories."""

from vlash.data.offsets import (
    BRANCH_VALID,
    IS_PAD,
    OFFSET,
    LeRobotSource,
    OffsetConfig,
    OffsetDataset,
    Trajectory,
    TrajectorySource,
    offset_indices,
)

__all__ = [
    "BRANCH_VALID",
    "IS_PAD",
    "OFFSET",
    "LeRobotSource",
    "OffsetConfig",
    "OffsetDataset",
    "Trajectory",
    "TrajectorySource",
    "offset_indices",
]
