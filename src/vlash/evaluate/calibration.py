"""Roll-forward calibration of a LeRobotDataset: which state estimator predicts s_{t+Δ}, with
numbers (`vlash.core.calibrate`), and the `vlash train` flags of the fitted action space.

    python -m vlash.evaluate.calibration --repo-id ORG/NAME [--root DIR] \\
        --kinds delta,delta,delta,effort [--low -1 --high 1] [--scale 0.01,,,] \\
        [--delays 1 2 4] [--json FILE]

A known scale (``--scale``: one value, or one per dim, empty = fit) is kept instead of
fitted; an effort dim's hold value (the gripper at rest) is printed with the flags.
"""

from __future__ import annotations

import argparse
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
    p.add_argument("--repo-id", required=True)
    p.add_argument("--root", default=None)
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
    states, actions = dataset_episodes(cfg.repo_id, cfg.root)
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
        f"{cfg.repo_id}: {len(states)} episodes; rms error / rms motion of s_(t+Δ), mean over"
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
