"""Record demonstrations on a gymnasium env into a LeRobotDataset (v3.0, no videos), the
dataset `vlash train` reads: a scripted expert (any ChunkPolicy) replanned every `replan`
steps, observation.state / observation.environment_state / action per frame, successful
episodes only by default (info["is_success"], or `success_fn`), at the env's own rate
(``env.metadata["render_fps"]``) unless `fps` is given.

    from vlash.evaluate.record import record
    record(make_env, expert, "me/reach", root="data/reach", episodes=300)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vlash.core import features


def record(
    make_env: Callable[[], Any],
    expert: Any,
    repo_id: str,
    *,
    root: str | Path,
    episodes: int,
    fps: int | None = None,
    replan: int = 1,
    max_steps: int = 500,
    only_successes: bool = True,
    seed: int = 0,
    task: str = "",
    state_key: str | None = None,
    env_state_key: str | Sequence[str] | None = None,
    max_tries: int | None = None,
    success_fn: Callable[[Mapping[str, Any]], Any] | None = None,
) -> Any:
    """Roll out `expert` and write `episodes` episodes; returns the LeRobotDataset.

    fps: the dataset's frame rate; None: the env's ``metadata["render_fps"]`` (an error
    when it has none: a wrong rate silently changes every time-based quantity downstream).
    success_fn: info dict -> bool (default: info["is_success"]). max_tries: rollouts before
    giving up (default 20 per episode); with no success in the first `EARLY_TRIES` rollouts
    it gives up at once, saying how the episodes ended."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy: import on use

    from vlash.runtime.adapters import GymRobot

    env = make_env()
    fps = _fps(env, fps)
    robot = GymRobot(
        env,
        expert.action_space,
        state_key=state_key,
        env_state_key=env_state_key,
        success_fn=success_fn,
    )
    robot.reset(seed=seed)
    first = robot.get_observation()
    feats: dict[str, dict[str, Any]] = {
        features.STATE: _feature(first[features.STATE][0]),
        features.ACTION: {
            "dtype": "float32",
            "shape": (expert.action_space.action_dim,),
            "names": None,
        },
    }
    if features.ENV_STATE in first:
        feats[features.ENV_STATE] = _feature(first[features.ENV_STATE][0])
    dataset = LeRobotDataset.create(repo_id, fps=fps, features=feats, root=root, use_videos=False)
    written, tried = 0, 0
    ended = {"terminated": 0, f"ran {max_steps} steps": 0}
    limit = max_tries if max_tries is not None else 20 * episodes
    while written < episodes:
        if tried >= limit or (written == 0 and tried >= EARLY_TRIES and limit > EARLY_TRIES):
            env.close()
            how = ", ".join(f"{v} {k}" for k, v in ended.items())
            raise RuntimeError(
                f"{written} of {episodes} episodes after {tried} tries: none of the failed "
                f"ones succeeded ({how}; max_steps={max_steps}); check the expert, max_steps "
                "and the success signal (success_fn), or pass only_successes=False"
            )
        robot.reset(seed=seed + tried)
        tried += 1
        frames = _episode(robot, expert, replan, max_steps)
        if only_successes and not robot.success_reported:
            env.close()
            raise RuntimeError(
                "the env reported no info['is_success'] in a whole episode: pass success_fn "
                "(info dict -> bool) or only_successes=False"
            )
        if only_successes and not robot.success()[0]:
            ended[
                "terminated"
                if robot.done()[0] and len(frames) < max_steps
                else f"ran {max_steps} steps"
            ] += 1
            continue
        for frame in frames:
            dataset.add_frame({**frame, features.TASK: task})
        dataset.save_episode()
        written += 1
    dataset.finalize()
    env.close()
    return dataset


EARLY_TRIES = 20
"""Rollouts without a single success after which `record` stops (not after 20 per episode)."""


def _fps(env: Any, fps: int | None) -> int:
    if fps is not None:
        return int(fps)
    rate = getattr(env, "metadata", {}).get("render_fps")
    if not rate:
        raise ValueError(
            "the env has no metadata['render_fps']: pass fps= (the rate the env steps at)"
        )
    return int(round(float(rate)))


def _feature(x: np.ndarray) -> dict[str, Any]:
    return {"dtype": "float32", "shape": tuple(np.shape(x)), "names": None}


def _episode(robot: Any, expert: Any, replan: int, max_steps: int) -> list[Mapping[str, Any]]:
    frames: list[Mapping[str, Any]] = []
    plan: list[np.ndarray] = []
    for _ in range(max_steps):
        obs = robot.get_observation()
        if not plan:
            plan = list(np.asarray(expert.infer(obs))[0][:replan])
        action = plan.pop(0)
        frame = {features.STATE: obs[features.STATE][0].astype(np.float32)}
        if features.ENV_STATE in obs:
            frame[features.ENV_STATE] = obs[features.ENV_STATE][0].astype(np.float32)
        frame[features.ACTION] = np.asarray(action, dtype=np.float32)
        frames.append(frame)
        robot.send_action(np.asarray(action)[None])
        if robot.done()[0]:
            break
    return frames
