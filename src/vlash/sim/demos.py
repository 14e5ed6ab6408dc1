"""Scripted-expert demonstrations written as a LeRobotDataset v3.0.

The expert re-plans every tick on a batch of environments; each environment's episode
(until it is done) becomes one dataset episode with ``observation.state`` (joint
positions, and velocities in the dynamics suite), ``observation.environment_state`` (world
vector), ``action`` (the expert's command: the first action of each chunk, delta or
absolute as the task is configured; with action noise the env executes it plus noise, as
in PI's Kinetix protocol, and the dataset records the command), optionally
``observation.images.top``, and the task instruction. With experts > 1 env b of each batch
is run by expert variant b % experts. `vlash train` and LeRobot's tools read
it like any recorded dataset; a ``vlash_sim.json`` beside it records how it was generated.
`expert_trajectories` gives the same episodes in memory (the trainer's ``sim_expert``
dataset kind).

    python -m vlash.sim.demos --task goalie --episodes 200 --root /tmp/goalie_demos
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vlash.cli_args import option, parse, usage_error
from vlash.core import features as _features
from vlash.data.offsets import Trajectory
from vlash.sim import image_obs as _image_obs
from vlash.sim import tasks as _tasks
from vlash.sim.tasks.base import IMAGE_KEY, ActionKind, Suite

if TYPE_CHECKING:
    from vlash.core.calibrate import Calibration

JOINT_NAMES = ["shoulder", "elbow"]
VELOCITY_NAMES = ["shoulder_velocity", "elbow_velocity"]
ObservationKind = Literal["symbolic", "image"]


@dataclass(frozen=True)
class DemoDatasetConfig:
    task: str = "goalie"
    action_kind: ActionKind = "delta"
    num_episodes: int = 100
    num_envs: int = 64
    """Environments rolled out together per batch."""
    seed: int = 0
    disturbance: float = 1.0
    horizon: int = 8
    only_successes: bool = True
    """Keep only episodes the expert won (imitation data should show the task done)."""
    images: bool = False
    image_size: int = 64
    suite: Suite = "kinematic"
    action_noise: float = 0.0
    experts: int = 1


def dataset_features(task: _tasks.ArmTask, images: bool = False) -> dict[str, dict[str, Any]]:
    """LeRobot feature spec of a task's frames."""
    state_names = JOINT_NAMES + (VELOCITY_NAMES if task.suite == "dynamics" else [])
    feats: dict[str, dict[str, Any]] = {
        _features.STATE: {
            "dtype": "float32",
            "shape": (len(state_names),),
            "names": state_names,
        },
        _features.ENV_STATE: {"dtype": "float32", "shape": (task.env_state_dim,), "names": None},
        _features.ACTION: {"dtype": "float32", "shape": (2,), "names": JOINT_NAMES},
    }
    if images:
        size = task.config.image_size
        feats[IMAGE_KEY] = {
            "dtype": "image",
            "shape": (size, size, 3),
            "names": ["height", "width", "channels"],
        }
    return feats


def rollout_batch(task: _tasks.ArmTask, expert, seed: int) -> list[dict[str, Any]]:
    """One batched closed-loop expert rollout -> per-env episodes (frames until done)."""
    task.reset(seed)
    keys = [_features.STATE, _features.ENV_STATE] + ([IMAGE_KEY] if task.config.render else [])
    frames: dict[str, list[np.ndarray]] = {k: [] for k in keys + [_features.ACTION]}
    alive: list[np.ndarray] = []
    while not task.done().all():
        obs = task.get_observation()
        alive.append(~task.done())
        action = expert.infer(obs)[:, 0]
        for k in keys:
            frames[k].append(np.asarray(obs[k]))
        frames[_features.ACTION].append(action)
        task.send_action(action)
    stacked = {k: np.stack(v, axis=1) for k, v in frames.items()}  # [B, T, ...]
    lengths = np.stack(alive, axis=1).sum(axis=1)
    success = task.success()
    return [
        {"length": int(lengths[b]), "success": bool(success[b])}
        | {k: v[b, : lengths[b]] for k, v in stacked.items()}
        for b in range(task.num_envs)
    ]


def expert_trajectories(
    task_name: str,
    num_episodes: int,
    action_kind: ActionKind = "delta",
    seed: int = 0,
    disturbance: float = 1.0,
    *,
    suite: Suite = "kinematic",
    action_noise: float = 0.0,
    experts: int = 1,
    observation: ObservationKind = "symbolic",
    image_size: int | None = None,
) -> list[Trajectory]:
    """`num_episodes` successful zero-delay expert episodes (batched rollouts, in memory) as
    offset-dataset trajectories: state and action per frame, the environment state as an
    observation column (read at t, never offset). observation="image": each trajectory
    also has ``images[observation.images.top]`` = the rendered frames [T, S, S, 3] uint8
    (`vlash.sim.image_obs.task_config`: S = `image_size`, default `image_obs.IMAGE_SIZE`,
    with its motion trail), read at t like the environment state."""
    if observation not in ("symbolic", "image"):
        raise ValueError(f"observation must be 'symbolic' or 'image', got {observation!r}")
    _tasks.task_classes(task_name)  # a clear error for an unknown task
    config = None
    if observation == "image":
        config = _image_obs.task_config(task_name, image_size or _image_obs.IMAGE_SIZE)
    task = _tasks.make_task(
        task_name,
        min(num_episodes, 1024 if observation == "symbolic" else 256),
        action_kind=action_kind,
        disturbance=disturbance,
        config=config,
        suite=suite,
        action_noise=action_noise,
    )
    expert = _tasks.make_expert(task, experts=experts)
    out: list[Trajectory] = []
    batch = 0
    while len(out) < num_episodes:
        for ep in rollout_batch(task, expert, seed=seed + 7919 * batch):
            if ep["success"] and len(out) < num_episodes:
                out.append(
                    Trajectory(
                        state=ep[_features.STATE],
                        action=ep[_features.ACTION],
                        task=task.instruction,
                        images={IMAGE_KEY: ep[IMAGE_KEY]} if IMAGE_KEY in ep else {},
                        observation={_features.ENV_STATE: ep[_features.ENV_STATE]},
                    )
                )
        batch += 1
        if batch > (20 if observation == "symbolic" else 80):
            raise RuntimeError(f"{task_name}: the expert succeeds too rarely to collect demos")
    return out


def expert_calibration(
    task_name: str,
    num_episodes: int,
    action_kind: ActionKind,
    seed: int,
    disturbance: float,
    *,
    suite: Suite = "kinematic",
    action_noise: float = 0.0,
    delays: tuple[int, ...] = (1, 2, 4),
) -> Calibration:
    """`vlash.core.calibrate` of the task's own action space on `num_episodes` expert demos
    (`expert_trajectories`): the units a user's `vlash calibrate` would fit for this arm."""
    from vlash.core.calibrate import calibrate

    trajs = expert_trajectories(
        task_name,
        num_episodes,
        action_kind,
        seed,
        disturbance,
        suite=suite,
        action_noise=action_noise,
    )
    space = _tasks.make_task(task_name, 1, action_kind=action_kind, suite=suite).action_space
    return calibrate([t.state for t in trajs], [t.action for t in trajs], space, delays)


def write_demos(repo_id: str, root: str | Path, cfg: DemoDatasetConfig = DemoDatasetConfig()):
    """Roll out the expert and write `cfg.num_episodes` episodes; returns the dataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy: import on use

    task_cls, _ = _tasks.task_classes(cfg.task)
    task_cfg = dataclasses.replace(
        task_cls.config_cls(), render=cfg.images, image_size=cfg.image_size
    )
    task = _tasks.make_task(
        cfg.task,
        cfg.num_envs,
        cfg.action_kind,
        cfg.seed,
        cfg.disturbance,
        config=task_cfg,
        suite=cfg.suite,
        action_noise=cfg.action_noise,
    )
    expert = _tasks.make_expert(task, horizon=cfg.horizon, experts=cfg.experts)
    fps = round(1.0 / task.config.dt)
    dataset = LeRobotDataset.create(
        repo_id,
        fps=fps,
        features=dataset_features(task, cfg.images),
        root=root,
        robot_type="vlash_planar_arm",
        use_videos=False,
    )
    written, batch, tried, won = 0, 0, 0, 0
    while written < cfg.num_episodes:
        if batch > 100 and written == 0:
            raise RuntimeError(f"the expert never succeeded on {cfg.task} in {tried} episodes")
        for episode in rollout_batch(task, expert, seed=cfg.seed + 1_000_003 * batch):
            tried += 1
            won += episode["success"]
            if written >= cfg.num_episodes or (cfg.only_successes and not episode["success"]):
                continue
            for i in range(episode["length"]):
                frame = {
                    _features.STATE: episode[_features.STATE][i].astype(np.float32),
                    _features.ENV_STATE: episode[_features.ENV_STATE][i].astype(np.float32),
                    _features.ACTION: episode[_features.ACTION][i].astype(np.float32),
                    _features.TASK: task.instruction,
                }
                if cfg.images:
                    frame[IMAGE_KEY] = episode[IMAGE_KEY][i]
                dataset.add_frame(frame)
            dataset.save_episode()
            written += 1
        batch += 1
    dataset.finalize()
    meta = {
        "generator": "vlash.sim.demos",
        "demo_config": dataclasses.asdict(cfg),
        "task_config": dataclasses.asdict(task.config),
        "expert_success_rate": won / max(tried, 1),
    }
    (Path(root) / "vlash_sim.json").write_text(json.dumps(meta, indent=2))
    return dataset


PROG = "python -m vlash.sim.demos"


@dataclass(frozen=True)
class DemosConfig:
    """Write scripted-expert demos (LeRobotDataset v3.0)."""

    root: str  # the dataset's directory (required)
    task: str = option("goalie", help=f"the task (valid: {' '.join(sorted(_tasks.TASKS))})")
    action_kind: ActionKind = "delta"  # the expert's action kind
    episodes: int = 100  # episodes to record
    num_envs: int = 64  # environments rolled out together per batch
    seed: int = 0  # the tasks' seed
    disturbance: float = 1.0  # the tasks' disturbance level
    images: bool = False  # record observation.images.top too
    suite: Suite = "kinematic"  # the arm model (vlash.sim.arm)
    action_noise: float = 0.0  # the env's noise on every command
    experts: int = 1  # expert variants (env b runs variant b mod N)
    repo_id: str | None = None  # the dataset's repo id (when unset: vlash/sim_TASK_KIND)


def main(argv: list[str] | None = None) -> None:
    args = parse(DemosConfig, argv, prog=PROG)
    if args.task not in _tasks.TASKS:
        raise usage_error(
            PROG, f"--task: {args.task!r} is not one of {' '.join(sorted(_tasks.TASKS))}"
        )
    cfg = DemoDatasetConfig(
        task=args.task,
        action_kind=args.action_kind,
        num_episodes=args.episodes,
        num_envs=args.num_envs,
        seed=args.seed,
        disturbance=args.disturbance,
        images=args.images,
        suite=args.suite,
        action_noise=args.action_noise,
        experts=args.experts,
    )
    repo_id = args.repo_id or f"vlash/sim_{args.task}_{args.action_kind}"
    ds = write_demos(repo_id, args.root, cfg)
    print(f"wrote {ds.num_episodes} episodes, {ds.num_frames} frames to {args.root}")


if __name__ == "__main__":
    main()
