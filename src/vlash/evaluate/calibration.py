"""Roll-forward calibration of a LeRobotDataset: which state estimator predicts s_{t+Δ}, with
numbers (`vlash.core.calibrate`), and the `vlash train` flags of the fitted action space.

    python -m vlash.evaluate.calibration --repo_id ORG/NAME [--root DIR] \\
        --kinds delta,delta,delta,effort [--low -1 --high 1] [--scale 0.01,,,] \\
        [--delays 1 2 4] [--json FILE]

or on a rollout of a gymnasium env instead of a dataset: one episode of step commands (a
command drawn uniformly per dim from ``--command_range`` (default: ``--low``/``--high``), held
``--hold`` steps), e.g. LeRobot's PushT, whose PD controller lags its absolute targets:

    python -m vlash.evaluate.calibration --env gym_pusht/PushT-v0 \\
        --env_kwargs '{"obs_type": "environment_state_agent_pos"}' --kinds absolute,absolute \\
        --low 0 --high 512 --command_range 100 400 --steps 300 --hold 10 [--json FILE]

A known scale (``--scale``: one value, or one per dim, empty = fit) is kept instead of
fitted; an effort dim's hold value (the gripper at rest) is printed with the flags.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from vlash.cli_args import parse, usage_error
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


PROG = "python -m vlash.evaluate.calibration"


@dataclass(frozen=True)
class CalibrationConfig:
    """Roll-forward calibration of a LeRobotDataset (or a gymnasium env's rollout)."""

    repo_id: str | None = None  # a LeRobotDataset (this or --env)
    env: str | None = None  # a gymnasium env id (or module:factory) to roll out instead
    root: str | None = None  # the dataset's local root
    imports: tuple[str, ...] = ()  # --env: modules to import first (--import MODULE, repeatable)
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # JSON, for --env
    steps: int = 300  # --env: rollout length
    hold: int = 10  # --env: steps each command is held
    # --env: the commands' range, LOW HIGH (when unset: --low / --high)
    command_range: tuple[float, float] | None = None
    seed: int = 0  # --env: reset and command seed
    kinds: str | None = None  # per action dim, comma-separated
    action_kind: str = "delta"  # every dim, when --kinds is absent
    low: str | None = None  # clip bound(s), one or one per dim
    high: str | None = None  # clip bound(s), one or one per dim
    # known state units per action unit: one value, or one per dim (empty: fit it)
    scale: str | None = None
    delays: tuple[int, ...] = (1, 2, 4)  # the Δs to calibrate at
    json: str | None = None  # write the results here


def _merge_imports(argv: list[str]) -> list[str]:
    """argparse's repeatable `--import MODULE` (the field is `imports`: `import` is a
    keyword) and any `--imports` as one `--imports=[...]`."""
    out, modules, seen, i = [], [], False, 0
    while i < len(argv):
        tok = argv[i]
        i += 1
        name, eq, value = tok.partition("=")
        if name not in ("--import", "--imports"):
            out.append(tok)
            continue
        seen = True
        if eq:
            modules += [m for m in value.strip("[]").split(",") if m]
        while not eq and i < len(argv) and not argv[i].startswith("--"):
            modules.append(argv[i])
            i += 1
    return out + [f"--imports=[{','.join(modules)}]"] if seen else out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cfg = parse(CalibrationConfig, _merge_imports(argv), prog=PROG)
    if (cfg.repo_id is None) == (cfg.env is None):
        raise usage_error(PROG, "give exactly one of --repo_id (a dataset) or --env (an env)")
    env_info: dict[str, Any] | None = None
    if cfg.repo_id is not None:
        states, actions = dataset_episodes(cfg.repo_id, cfg.root)
        source_name = cfg.repo_id
    elif cfg.env is not None:
        if not cfg.kinds:
            raise usage_error(PROG, "--env needs --kinds (one per action dim)")
        n = len(cfg.kinds.split(","))
        lo, hi = (
            ((cfg.command_range[0],) * n, (cfg.command_range[1],) * n)
            if cfg.command_range
            else (_floats(cfg.low, n), _floats(cfg.high, n))
        )
        if lo is None or hi is None:
            raise usage_error(PROG, "--env needs --command_range, or --low and --high")
        states, actions = step_command_rollout(
            cfg.env,
            dict(cfg.env_kwargs),
            list(cfg.imports),
            cfg.steps,
            cfg.hold,
            lo,
            hi,
            cfg.seed,
        )
        source_name = f"{cfg.env} ({len(states[0])} steps, a command held {cfg.hold} steps)"
        env_info = {
            "id": cfg.env,
            "kwargs": dict(cfg.env_kwargs),
            "steps": len(states[0]),
            "hold": cfg.hold,
            "command_low": list(lo),
            "command_high": list(hi),
            "seed": cfg.seed,
        }
    s_dim, a_dim = states[0].shape[1], actions[0].shape[1]
    kinds = cast(
        tuple[DimKind, ...], tuple(cfg.kinds.split(",") if cfg.kinds else [cfg.action_kind] * a_dim)
    )
    if len(kinds) != a_dim:
        raise usage_error(
            PROG, f"--kinds has {len(kinds)} entries, the dataset's actions have {a_dim} dims"
        )
    source = tuple(i if i < a_dim and kinds[i] != "effort" else None for i in range(s_dim))
    space = ActionSpace(kinds, s_dim, source).with_units(
        low=_floats(cfg.low, a_dim), high=_floats(cfg.high, a_dim)
    )
    known = _known_scale(cfg.scale, a_dim)
    if known is not None and len(known) != a_dim:
        raise usage_error(
            PROG, f"--scale has {len(known)} entries, the dataset's actions have {a_dim} dims"
        )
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
                "delays": list(cfg.delays),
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
