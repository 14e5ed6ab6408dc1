"""A scripted pick-and-place expert with noise: inverse kinematics to waypoints.

Per env a small state machine walks the phases above -> descend -> close -> lift -> move ->
lower -> release -> retreat. The commanded tool point moves toward the phase's waypoint in
a straight line at the phase's speed (each episode draws a speed factor), and each tick's
action is the analytic IK of that point (`vlash.sim.manip.ik`) plus the gripper command.
Waypoints are read from the live world state when a phase starts (the bottom cube of a
stack is followed while moving). Noise: the grasp point is offset by a few millimetres, and
Gaussian noise is added to the joint targets each tick (the demonstrations are not perfect).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlash.sim.manip import ik as _ik
from vlash.sim.manip import scene as _scene
from vlash.sim.manip.tasks import GRIPPER, ManipTask

PHASES = ("above", "descend", "close", "lift", "move", "lower", "release", "retreat")


@dataclass(frozen=True)
class ExpertConfig:
    speed: float = 0.20
    """Tool speed in free moves (m/s)."""
    approach_speed: float = 0.10
    """Tool speed when descending onto a cube or lowering it."""
    speed_jitter: float = 0.2
    """Each episode's speeds are scaled by U(1 - jitter, 1 + jitter)."""
    hover: float = 0.07
    """Height of the tool above its grasp / release point in free moves (m)."""
    close_ticks: int = 5
    release_ticks: int = 4
    grasp_noise: float = 0.003
    """Uniform offset of the grasp point (m)."""
    joint_noise: float = 0.004
    """Std of the Gaussian noise on each joint target (rad)."""
    drift: float = 0.0
    """DART-style (Laskey et al. 2017) disturbance when recording: in the free moves
    (`DRIFT_PHASES`) the arm is sent the expert's targets plus a slowly varying offset
    (an Ornstein-Uhlenbeck process with this stationary std, rad) while the clean targets
    are recorded; it fades out before each descent. Without it every demo's arm heads
    straight for its cube, so a policy can read the rest of the plan from where the arm
    already is and never learns to find the cube in the image (behaviour cloning's
    copycat problem); with it the labels point back to the cube from off-path states."""
    drift_ticks: float = 10.0
    """Correlation time of the drift (ticks)."""


DRIFT_PHASES = ("above", "move", "retreat")


class ManipExpert:
    """Closed-loop scripted expert for a `ManipTask` batch (reads the simulator's state)."""

    def __init__(self, task: ManipTask, config: ExpertConfig | None = None, seed: int = 0):
        self.task = task
        self.config = config if config is not None else ExpertConfig()
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self) -> None:
        n, c = self.task.num_envs, self.config
        self.phase = np.zeros(n, dtype=int)
        self.wait = np.zeros(n, dtype=int)
        self.cmd = self.task.tcp()
        self.gripper = np.zeros(n)
        self.scale = self.rng.uniform(1 - c.speed_jitter, 1 + c.speed_jitter, n)
        self.offset = self.rng.uniform(-c.grasp_noise, c.grasp_noise, (n, 2))
        rows = np.arange(n)
        self.yaw = self.task.cube_poses()[rows, self.task.pick, 3]
        self.roll = self.task.state()[:, 4].copy()
        self.drift: np.ndarray = np.zeros((n, GRIPPER))

    def _waypoint(self, b: int) -> np.ndarray:
        t, c = self.task, self.config
        phase = PHASES[self.phase[b]]
        if phase in ("above", "descend", "close", "lift"):
            cube = t.cube_poses()[b, t.pick[b]]
            xy = cube[:2] + self.offset[b]
            z = _scene.CUBE_HALF if phase in ("descend", "close") else _scene.CUBE_HALF + c.hover
            return np.array([*xy, z])
        xy = t.place_target()[b]
        z_place = t.place_height()[b]
        if phase in ("lower", "release"):
            return np.array([*xy, z_place])
        return np.array([*xy, z_place + c.hover])

    def act(self) -> np.ndarray:
        """[B, 6] this tick's action (absolute joint targets; the task's delta variant gets
        them minus the measured joints)."""
        t, c = self.task, self.config
        dt = t.config.dt
        for b in range(t.num_envs):
            for _ in range(2):  # a phase that is already reached hands over this tick
                phase = PHASES[self.phase[b]]
                goal = self._waypoint(b)
                speed = c.approach_speed if phase in ("descend", "lower") else c.speed
                gap = goal - self.cmd[b]
                dist = float(np.linalg.norm(gap))
                stepped = speed * self.scale[b] * dt
                self.cmd[b] = goal if dist <= stepped else self.cmd[b] + gap * (stepped / dist)
                if phase == "close":
                    self.gripper[b] = 1.0
                elif phase == "release":
                    self.gripper[b] = 0.0
                if dist > stepped:
                    break
                if phase in ("close", "release"):
                    self.wait[b] += 1
                    need = c.close_ticks if phase == "close" else c.release_ticks
                    if self.wait[b] < need:
                        break
                    self.wait[b] = 0
                if self.phase[b] == len(PHASES) - 1:
                    break
                self.phase[b] += 1
        q = _ik.inverse_kinematics(self.cmd, self.yaw, roll_near=self.roll)
        self.roll = q[:, 4].copy()
        q = q + self.rng.normal(0.0, c.joint_noise, q.shape)
        action = np.hstack([q, self.gripper[:, None]])
        if t.action_kind == "delta":
            action[:, :GRIPPER] -= t.state()[:, :GRIPPER]
        return action

    def disturbance(self) -> np.ndarray:
        """[B, 6] this tick's drift added to the sent (not the recorded) action: one OU
        step in `DRIFT_PHASES`, halved every tick in the others (gone before a grasp)."""
        c = self.config
        if c.drift <= 0:
            return np.zeros((self.task.num_envs, GRIPPER + 1))
        a = np.exp(-1.0 / c.drift_ticks)
        free = np.isin(np.asarray(PHASES)[self.phase], DRIFT_PHASES)[:, None]
        kick = c.drift * np.sqrt(1 - a * a) * self.rng.normal(size=self.drift.shape)
        self.drift = np.where(free, a * self.drift + kick, 0.5 * self.drift)
        return np.hstack([self.drift, np.zeros((self.task.num_envs, 1))])


def rollout(task: ManipTask, expert: ManipExpert, seed: int | None = None, record: bool = False):
    """Run the expert closed-loop (no delay) until every env is done. Returns (success [B],
    completion ticks [B], frames): frames is a list per tick of (observation, action) when
    `record`, else empty. With `ExpertConfig.drift` the arm is sent the action plus the
    expert's disturbance; the frames keep the clean action (the label)."""
    task.reset(seed)
    expert.reset()
    frames = []
    while not task.done().all():
        obs = task.get_observation() if record else None
        action = expert.act()
        if record:
            frames.append((obs, action, task.done().copy()))
        task.send_action(action + expert.disturbance())
    return task.success(), task.completion_ticks(), frames
