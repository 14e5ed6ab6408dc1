"""A scripted chunk policy for the manipulation suite: the expert's waypoints, planned from
one observation (implements vlash.runtime.interfaces.ChunkPolicy).

The closed-loop expert (`vlash.sim.manip.expert`) keeps a phase per env; a chunk policy run
by the engine gets only an observation, possibly stale (naive) or with the state rolled
forward (VLASH). So the planner reads its phase from the observation: the joint state (the
tool point by forward kinematics, the gripper's closure), the world vector (cube and pad
positions) and the instruction (which cube, which pad or cube it goes on), and plans H
actions along the waypoints from there (with a rolled-forward state, whether the cube is
held is read from the measured state the engine passes beside it, at the images' time):

    cube not held, gripper open     -> above the cube, descend, close (and hold)
    cube held (closed, at the tool) -> lift, move above the target, lower, release
    closed on nothing / placed      -> open and rise (a missed grasp is retried)

The tool point moves in straight lines at the expert's speeds (no noise, no jitter); each
action is the analytic IK of the point plus the gripper command. It is privileged (it reads
the cube poses), so it measures what the engine's modes and quantization do to a policy that
plans correctly from what it is given, not what a learned policy learns.
"""

from __future__ import annotations

import re

import numpy as np

from vlash.core import features as _features
from vlash.core.action_space import ActionSpace
from vlash.runtime.interfaces import Observation, RTCGuidance
from vlash.sim.manip import ik as _ik
from vlash.sim.manip import scene as _scene
from vlash.sim.manip.expert import ExpertConfig
from vlash.sim.manip.tasks import GRIPPER, TASKS
from vlash.sim.manip.tasks import action_space as manip_action_space

_PUT = re.compile(r"put the (\w+) cube on the (\w+) pad")
_STACK = re.compile(r"stack the (\w+) cube on the (\w+) cube")


class ManipPlanner:
    """Chunks [B, H, 6] for a batch of one task's envs (see the module docstring)."""

    supports_rtc = False

    def __init__(
        self,
        task_name: str,
        horizon: int = 16,
        fps: int = 20,
        config: ExpertConfig | None = None,
        action_space: ActionSpace | None = None,
    ):
        """action_space: what the engine's roll-forward uses (default: the task's, absolute
        targets reached in one tick, the measured gripper closure kept); e.g. with the
        servos' fitted lag
        (`ActionSpace.gain`, `vlash.core.calibrate`)."""
        if task_name not in TASKS:
            raise ValueError(f"unknown manipulation task {task_name!r}; valid: {sorted(TASKS)}")
        cls = TASKS[task_name]
        self.cubes, self.pads = cls.cubes, cls.pads
        self.sides = getattr(cls, "SIDES", ())
        self._horizon = horizon
        self.dt = 1.0 / fps
        self.config = config if config is not None else ExpertConfig()
        self._space = action_space or manip_action_space("absolute")

    @property
    def horizon(self) -> int:
        return self._horizon

    @property
    def action_space(self) -> ActionSpace:
        return self._space

    def _goal(self, text: str) -> tuple[int, str, int]:
        """(cube index to pick, "pad" | "cube", index of the pad or cube it goes on)."""
        if m := _STACK.fullmatch(text):
            return self.cubes.index(m[1]), "cube", self.cubes.index(m[2])
        if m := _PUT.fullmatch(text):
            where = m[2]
            pad = self.sides.index(where) if where in self.sides else self.pads.index(where)
            return self.cubes.index(m[1]), "pad", pad
        raise ValueError(f"cannot parse the instruction {text!r}")

    def infer(self, observation: Observation, rtc: RTCGuidance | None = None) -> np.ndarray:
        if rtc is not None:
            raise ValueError("the scripted planner has no RTC guidance")
        state = np.asarray(observation[_features.STATE], dtype=np.float64)
        seen = np.asarray(observation.get(_features.OBSERVED_STATE, state), dtype=np.float64)
        world = np.asarray(observation[_features.ENV_STATE], dtype=np.float64)
        texts = observation[_features.TASK]
        texts = [texts] * len(state) if isinstance(texts, str) else list(texts)
        nc = len(self.cubes)
        cubes = world[:, : 4 * nc].reshape(len(state), nc, 4)
        pads = world[:, 4 * nc :].reshape(len(state), -1, 2)
        out = np.empty((len(state), self._horizon, 6))
        for b in range(len(state)):
            out[b] = self._plan(state[b], seen[b], cubes[b], pads[b], texts[b])
        return out

    def _plan(
        self, state: np.ndarray, seen: np.ndarray, cubes: np.ndarray, pads: np.ndarray, text: str
    ) -> np.ndarray:
        """One env's chunk: planned from `state` (rolled forward by VLASH, else measured);
        whether the cube is held is read at the observation's time, from `seen` (the
        measured state) and the cube poses, which are as observed."""
        c = self.config
        pick, kind, onto = self._goal(text)
        tcp = _ik.forward_tcp(state[None, :5])[0]
        closure = state[GRIPPER]
        cube = cubes[pick]
        if kind == "pad":
            target_xy, place_z = pads[onto], _scene.CUBE_HALF + 0.006
        else:
            target_xy, place_z = cubes[onto, :2], 3 * _scene.CUBE_HALF + 0.006
        near = 0.006
        seen_tcp = _ik.forward_tcp(seen[None, :5])[0]
        held = seen[GRIPPER] > 0.6 and np.linalg.norm(cube[:3] - seen_tcp) < 0.02
        placed = np.all(np.abs(cube[:2] - target_xy) < _scene.PAD_HALF * 0.5) and cube[2] < place_z
        hover = _scene.CUBE_HALF + c.hover
        grasp = np.array([*cube[:2], _scene.CUBE_HALF])
        at_grasp = np.linalg.norm(tcp - grasp) < 0.008
        # segments: (point, speed, gripper, dwell ticks); the last one is held to the end
        segs: list[tuple[np.ndarray, float, float, int]] = []
        if held:
            carry = place_z + c.hover
            if np.linalg.norm(tcp[:2] - target_xy) > near:
                segs.append((np.array([*tcp[:2], max(tcp[2], carry)]), c.speed, 1.0, 0))
                segs.append((np.array([*target_xy, carry]), c.speed, 1.0, 0))
            place = np.array([*target_xy, place_z])
            segs.append((place, c.approach_speed, 1.0, 0))
            segs.append((place, c.speed, 0.0, c.release_ticks))
            segs.append((np.array([*target_xy, carry]), c.speed, 0.0, 0))
        elif at_grasp and not placed:  # closing on the cube: finish closing, then lift
            segs.append((grasp, c.speed, 1.0, c.close_ticks))
            segs.append((grasp + [0, 0, c.hover], c.speed, 1.0, 0))
        elif max(closure, seen[GRIPPER]) > 0.3 or placed:  # closed on nothing, or done: open, rise
            segs.append((np.array([*tcp[:2], max(tcp[2], hover)]), c.speed, 0.0, 0))
        else:
            if np.linalg.norm(tcp[:2] - cube[:2]) > near:
                if tcp[2] < hover - 0.01:
                    segs.append((np.array([*tcp[:2], hover]), c.speed, 0.0, 0))
                segs.append((np.array([*cube[:2], hover]), c.speed, 0.0, 0))
            segs.append((grasp, c.approach_speed, 0.0, 0))
            segs.append((grasp, c.speed, 1.0, c.close_ticks))
            segs.append((grasp + [0, 0, c.hover], c.speed, 1.0, 0))
        points, grip = self._walk(tcp, segs)
        q = _ik.inverse_kinematics(points, cube[3], roll_near=np.full(len(points), state[4]))
        return np.hstack([q, grip[:, None]])

    def _walk(
        self, start: np.ndarray, segs: list[tuple[np.ndarray, float, float, int]]
    ) -> tuple[np.ndarray, np.ndarray]:
        """H tool points along the segments at their speeds (a segment with a dwell stays at
        its point that many ticks once reached), and the gripper at each."""
        points = np.empty((self._horizon, 3))
        grip = np.empty(self._horizon)
        p, k, waited = start.copy(), 0, 0
        for i in range(self._horizon):
            while True:
                goal, speed, g, dwell = segs[k]
                gap = goal - p
                dist = float(np.linalg.norm(gap))
                step = speed * self.dt
                if dist > step or k == len(segs) - 1:
                    p = goal.copy() if dist <= step else p + gap * (step / dist)
                    break
                if waited < dwell:  # at the point: wait here this tick
                    p, waited = goal.copy(), waited + 1
                    break
                k, waited = k + 1, 0  # the next segment starts here
            points[i], grip[i] = p, g
        return points, grip
