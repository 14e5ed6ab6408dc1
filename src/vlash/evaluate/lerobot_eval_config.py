"""The options of `vlash eval --env.type=...` (`vlash.evaluate.lerobot_env`): LeRobot's
EnvConfig registry as the `env` field, as `lerobot-eval` parses it. A module of its own
because its annotations must resolve LeRobot's EnvConfig at parse time; only this grammar
imports it."""

from dataclasses import dataclass, field
from typing import Any

from lerobot.envs.configs import EnvConfig

from vlash.cli_args import option
from vlash.evaluate.gym_eval import DELAYS, METHODS_WITHOUT_HEAD
from vlash.runtime.methods import describe


@dataclass(frozen=True)
class EvalPolicyConfig:
    path: str | None = None  # a vlash or LeRobot checkpoint (dir or hub id; required)
    device: str | None = None  # torch device (default cpu)


@dataclass(frozen=True)
class LeRobotEvalConfig:
    """`vlash eval --env.type=TYPE --policy.path=CKPT`: success vs inference delay on
    LeRobot's simulators (a YAML of these fields: --config_path, alias --config)."""

    env: EnvConfig | None = None
    """LeRobot's EnvConfig (required): --env.type=pusht|aloha|libero|... and its fields."""
    policy: EvalPolicyConfig = field(default_factory=EvalPolicyConfig)
    """The checkpoint (--policy.path) and its device (--policy.device)."""
    methods: tuple[str, ...] = option(
        ("sync", "naive", "vlash"),
        help="alias --modes; methods of the registry (vlash.runtime.methods). Valid: "
        + describe(METHODS_WITHOUT_HEAD),
    )
    delays: tuple[int, ...] = DELAYS  # inference delays Δ in control steps
    execution_horizon: int | None = option(
        None, help="K of every point (the paper's LIBERO protocol: 5); default: K = max(Δ, 1)"
    )
    horizons: tuple[int, ...] = ()  # execution horizons K of the horizon panel
    horizon_delay: int = 1  # Δ of the horizon panel
    n_episodes: int = 10  # episodes per task and point; alias --n
    batch_size: int = 10  # envs per vector env
    max_steps: int | None = None  # default: the env's episode length
    estimator: str | None = None  # module:fn roll-forward
    videos: int = 0  # episodes rendered per point
    out: str = "outputs/eval"  # where eval.{csv,json,png} go
    json: str | None = None  # also write the JSON here
    seed: int = 1000  # env seed of every point (lerobot-eval's default)
    action_space: dict[str, Any] | None = option(
        None,
        help="the roll-forward of a checkpoint without vlash.json, as a mapping (YAML): kinds "
        "(one per action dim, or one for all), state_source (one per state dim; -1 / null: "
        "driven by no action), scale / low / high",
    )


ALIASES = {"config": "config_path", "modes": "methods", "n": "n_episodes"}
