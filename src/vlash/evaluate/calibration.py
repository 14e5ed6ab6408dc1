"""Roll-forward calibration of a LeRobotDataset: which state estimator predicts s_{t+Δ}, with
numbers (`vlash.core.calibrate`), and the `vlash train` flags of the fitted action space.

    python -m vlash.evaluate.calibration --repo-id ORG/NAME [--root DIR] \\
        --kinds delta,delta,delta,effort [--low -1 --high 1] [--scale 0.01,,,] \\
        [--delays 1 2 4] [--json FILE]

or on a rollout of a gymnasium env instead of a dataset: one episode of step commands (a
command drawn uniformly per dim from ``--command-range`` (default: ``--low``/``--high``), held
``--hold`` steps), e.g. LeRobot's PushT, whose PD controller lags its absolute targets:

    python -m vlash.evaluate.calibration --env gym_pusht/PushT-v0 \\
        --env-kwargs '{"obs_type": "environment_state_agent_pos"}' --kinds absolute,absolute \\
        --low 0 --high 512 --command-range 100 400 --steps 300 --hold 10 [--json FILE]

A known scale (``--scale``: one value, or one per dim, empty = fit) is kept instead of
fitted; an effort dim's hold value (the gripper at rest) is printed with the flags.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from vlash.core.action_space import ActionSpace, DimKind
from vlash.core.calibrate import Calibration, calibrate
from vlash.report import table, write_json


def _floats(text: str | None, dim: int) -> tuple[float, ...] | None:
    if text is None:
        return None
    vals = [float(v) for v in text.split(",")]
    return tuple(vals * dim) if len(vals) == 1 else tuple(vals)


def _known_scale(text: str | None, dim: int) -> tuple[float | None, ...] | None:
    """``--scale``: "0.01" (every dim) or "0.01,,0.01,1" (empty: fit that dim)."""
    if text is None:
        return None
    vals = [None if v.strip() == "" else float(v) for v in text.split(",")]
    return tuple(vals * dim) if len(vals) == 1 else tuple(vals)


def dataset_episodes(repo_id: str, root: str | None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(states, actions) per episode of a LeRobotDataset (observation.state, action)."""
    from vlash.data.offsets import LeRobotSource

    source = LeRobotSource.from_repo(repo_id, root=root)
    state, action = source.state.numpy(), source.action.numpy()
    starts, ends = source.episode_bounds
    return (
        [state[a:b] for a, b in zip(starts, ends, strict=True)],
        [action[a:b] for a, b in zip(starts, ends, strict=True)],
    )


def step_command_rollout(
    env_id: str,
    env_kwargs: dict[str, Any],
    imports: list[str],
    steps: int,
    hold: int,
    low: tuple[float, ...],
    high: tuple[float, ...],
    seed: int = 0,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(states, actions) of one episode of the env (one array each): every `hold` steps a new
    command, uniform in [low, high] per dim, sent until the next; the state is the env's
    robot state (`GymObsMap`: agent_pos, observation.state, ...). Stops early at the
    episode's end."""
    from vlash.core import features
    from vlash.evaluate.gym_eval import env_factory
    from vlash.runtime.adapters import GymObsMap

    env = env_factory(env_id, env_kwargs, imports)()
    obs_map = GymObsMap()
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    states, actions = [], []
    command = lo
    for t in range(steps):
        if t % hold == 0:
            command = rng.uniform(lo, hi)
        states.append(np.asarray(obs_map(obs, False)[features.STATE], dtype=np.float64))
        actions.append(command)
        obs, _, terminated, truncated, _ = env.step(command.astype(np.float32))
        if terminated or truncated:
            break
    env.close()
    return [np.array(states)], [np.array(actions)]


def train_flags(cal: Calibration) -> list[str]:
    """The `vlash train` overrides of the fitted space."""
    space = cal.fitted

    def lst(v: tuple[float, ...] | None) -> str:
        return "[" + ",".join(f"{x:.6g}" for x in (v or ())) + "]"

    flags = [f"--dataset.action_kinds=[{','.join(space.kinds)}]"]
    if space.scale is not None:
        flags.append(f"--dataset.action_scale={lst(space.scale)}")
    if space.low is not None:
        flags.append(f"--dataset.action_low={lst(space.low)}")
    if space.high is not None:
        flags.append(f"--dataset.action_high={lst(space.high)}")
    if space.gain is not None:
        flags.append(f"--dataset.action_gain={lst(space.gain)}")
    if any(h is not None for h in cal.hold):  # nan: the default hold of a non-effort dim
        flags.append(
            f"--dataset.action_hold={lst(tuple(math.nan if h is None else h for h in cal.hold))}"
        )
    return flags


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m vlash.evaluate.calibration", description=__doc__.splitlines()[0]
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--repo-id", help="a LeRobotDataset")
    src.add_argument("--env", help="a gymnasium env id (or module:factory) to roll out instead")
    p.add_argument("--root", default=None)
    p.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE")
    p.add_argument("--env-kwargs", default="{}", help="JSON, for --env")
    p.add_argument("--steps", type=int, default=300, help="--env: rollout length")
    p.add_argument("--hold", type=int, default=10, help="--env: steps each command is held")
    p.add_argument(
        "--command-range",
        nargs=2,
        type=float,
        default=None,
        metavar=("LOW", "HIGH"),
        help="--env: the commands' range (default: --low / --high)",
    )
    p.add_argument("--seed", type=int, default=0, help="--env: reset and command seed")
    p.add_argument("--kinds", default=None, help="per action dim, comma-separated")
    p.add_argument("--action-kind", default="delta", help="every dim, when --kinds is absent")
    p.add_argument("--low", default=None, help="clip bound(s), one or one per dim")
    p.add_argument("--high", default=None)
    p.add_argument(
        "--scale",
        default=None,
        help="known state units per action unit: one value, or one per dim (empty: fit it)",
    )
    p.add_argument("--delays", nargs="*", type=int, default=[1, 2, 4])
    p.add_argument("--json", default=None)
    cfg = p.parse_args(argv)
    env_info: dict[str, Any] | None = None
    if cfg.repo_id:
        states, actions = dataset_episodes(cfg.repo_id, cfg.root)
        source_name = cfg.repo_id
    else:
        if not cfg.kinds:
            p.error("--env needs --kinds (one per action dim)")
        n = len(cfg.kinds.split(","))
        lo, hi = (
            ((cfg.command_range[0],) * n, (cfg.command_range[1],) * n)
            if cfg.command_range
            else (_floats(cfg.low, n), _floats(cfg.high, n))
        )
        if lo is None or hi is None:
            p.error("--env needs --command-range, or --low and --high")
        states, actions = step_command_rollout(
            cfg.env, json.loads(cfg.env_kwargs), cfg.imports, cfg.steps, cfg.hold, lo, hi, cfg.seed
        )
        source_name = f"{cfg.env} ({len(states[0])} steps, a command held {cfg.hold} steps)"
        env_info = {
            "id": cfg.env,
            "kwargs": json.loads(cfg.env_kwargs),
            "steps": len(states[0]),
            "hold": cfg.hold,
            "command_low": list(lo),
            "command_high": list(hi),
            "seed": cfg.seed,
        }
    s_dim, a_dim = states[0].shape[1], actions[0].shape[1]
    kinds: tuple[DimKind, ...] = tuple(
        cfg.kinds.split(",") if cfg.kinds else [cfg.action_kind] * a_dim
    )
    if len(kinds) != a_dim:
        p.error(f"--kinds has {len(kinds)} entries, the dataset's actions have {a_dim} dims")
    source = tuple(i if i < a_dim and kinds[i] != "effort" else None for i in range(s_dim))
    space = ActionSpace(kinds, s_dim, source).with_units(
        low=_floats(cfg.low, a_dim), high=_floats(cfg.high, a_dim)
    )
    known = _known_scale(cfg.scale, a_dim)
    if known is not None and len(known) != a_dim:
        p.error(f"--scale has {len(known)} entries, the dataset's actions have {a_dim} dims")
    cal = calibrate(states, actions, space, delays=cfg.delays, known_scale=known)
    rows: list[dict[str, Any]] = []
    for d in cfg.delays:
        row: dict[str, Any] = {"Δ": d, "best": cal.best(d)}
        for name, per_dim in cal.errors[d].items():
            vals = [per_dim[j] for j in cal.dims]
            row[name] = float(np.nanmean(vals)) if vals else None
        rows.append(row)
    names = list(cal.errors[cfg.delays[0]])
    print(
        f"{source_name}: {len(states)} episodes; rms error / rms motion of s_(t+Δ), mean over"
        f" the driven state dims {list(cal.dims)} (0 exact, 1 = no roll-forward):"
    )
    print(table(rows, [("Δ", "Δ")] + [(n, n) for n in names] + [("best", "best")]))
    flags = train_flags(cal)
    for i, h in enumerate(cal.hold):
        if h is not None:
            print(f"effort dim {i}: hold value {h:.6g} (median first command of the episodes)")
    print("\nfitted action space for vlash train:\n  " + " \\\n  ".join(flags))
    if cfg.json:
        write_json(
            cfg.json,
            {
                "dataset": cfg.repo_id,
                "env": env_info,
                "kinds": list(kinds),
                "delays": cfg.delays,
                "dims": cal.dims,
                "rows": rows,
                "scale": cal.scale,
                "gain": cal.gain,
                "hold": cal.hold,
                "errors": cal.errors,
                "train_flags": flags,
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
