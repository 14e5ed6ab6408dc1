"""A planar two-link arm under joint position control, shared by every simulated task.

The arm tracks a joint target with a per-joint speed limit: each tick a joint moves toward
its target by at most ``max_joint_velocity * dt`` and stops at its limits. So a command that
respects the limit is reached exactly in one tick (roll-forward of delta or absolute actions
is exact), and a command that does not is followed as fast as the motors allow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ArmConfig:
    """Geometry and motor limits. Angles in rad: q1 from the +x axis, q2 relative to link 1."""

    link_lengths: tuple[float, float] = (0.5, 0.4)
    joint_low: tuple[float, float] = (-0.5 * math.pi, -2.8)
    joint_high: tuple[float, float] = (1.5 * math.pi, 2.8)
    max_joint_velocity: float = 3.0
    elbow: float = 1.0
    """IK branch: the sign of q2 the scripted experts use (one branch keeps IK continuous)."""

    @property
    def reach(self) -> float:
        return self.link_lengths[0] + self.link_lengths[1]


def forward_kinematics(cfg: ArmConfig, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """q [..., 2] -> (elbow [..., 2], end effector [..., 2]) in the base frame."""
    l1, l2 = cfg.link_lengths
    a1 = q[..., 0]
    a12 = a1 + q[..., 1]
    elbow = np.stack([l1 * np.cos(a1), l1 * np.sin(a1)], axis=-1)
    ee = elbow + np.stack([l2 * np.cos(a12), l2 * np.sin(a12)], axis=-1)
    return elbow, ee


def end_effector(cfg: ArmConfig, q: np.ndarray) -> np.ndarray:
    return forward_kinematics(cfg, q)[1]


def inverse_kinematics(
    cfg: ArmConfig, target: np.ndarray, q_ref: np.ndarray | None = None
) -> np.ndarray:
    """Joint angles that put the end effector at `target` [..., 2] (projected onto the
    reachable annulus), on the `cfg.elbow` branch; q1 is unwrapped to the 2*pi copy nearest
    `q_ref` [..., 2] so paths never spin the shoulder a full turn."""
    l1, l2 = cfg.link_lengths
    x, y = target[..., 0], target[..., 1]
    r = np.hypot(x, y)
    r_c = np.clip(r, abs(l1 - l2) + 1e-3, l1 + l2 - 1e-6)
    cos_q2 = np.clip((r_c**2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0, 1.0)
    q2 = cfg.elbow * np.arccos(cos_q2)
    q1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    if q_ref is not None:
        q1 = q1 + 2 * np.pi * np.round((q_ref[..., 0] - q1) / (2 * np.pi))
    q = np.stack([q1, q2], axis=-1)
    return np.clip(q, cfg.joint_low, cfg.joint_high)


def step_joints(cfg: ArmConfig, q: np.ndarray, target: np.ndarray, dt: float) -> np.ndarray:
    """One tick of position control: move toward `target` at most the speed limit allows."""
    max_step = cfg.max_joint_velocity * dt
    q_new = q + np.clip(target - q, -max_step, max_step)
    return np.clip(q_new, cfg.joint_low, cfg.joint_high)


def plan_joint_path(
    cfg: ArmConfig, q0: np.ndarray, q_goal: np.ndarray, dt: float, margin: float = 1e-6
) -> np.ndarray:
    """Speed-limited joint path that follows per-tick goals: q0 [B, 2], q_goal [B, H, 2] ->
    [B, H, 2], the joint positions after each of the H ticks. Each tick's step stays just
    inside the limit so the arm reproduces the path exactly when it executes it."""
    max_step = cfg.max_joint_velocity * dt * (1.0 - margin)
    path = np.empty_like(q_goal)
    q = q0
    for i in range(q_goal.shape[1]):
        q = np.clip(
            q + np.clip(q_goal[:, i] - q, -max_step, max_step), cfg.joint_low, cfg.joint_high
        )
        path[:, i] = q
    return path
