"""How far VLASH's roll-forward is from where the arm really is, per state dim, on the
scripted expert's own demos (no learned policy involved): the measured part of "why VLASH
loses to naive on the dynamics suite with absolute targets".

    python -m vlash.bench.rollforward_error --suite dynamics --action_kind absolute \
        --tasks goalie balance catch --json docs/results/rollforward_dynamics_absolute.json

For every demo frame t and Δ, the state after the Δ commands a_t..a_{t+Δ-1} is predicted by
each estimator of `vlash.core.calibrate` and compared with the recorded s_{t+Δ}; the table is
the RMS error over the RMS motion |s_{t+Δ} - s_t|, per state dim (1.0 = as wrong as not
rolling forward at all for a dim that moves):

    none    s_t (naive's conditioning)
    space   the action space's rules: absolute q <- the last target, q̇ kept as observed
    fitted  the same with the servo's lag fitted (s += gain (target - s) per tick)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlash.cli_args import parse
from vlash.report import machine, table, write_json


def measure(
    task: str,
    suite: str,
    action_kind: str,
    delays: list[int],
    episodes: int,
    action_noise: float,
    seed: int = 0,
) -> dict[str, Any]:
    from vlash.bench.delays_train import DISTURBANCE
    from vlash.sim import demos

    cal = demos.expert_calibration(
        task,
        episodes,
        action_kind,  # type: ignore[arg-type]
        seed,
        DISTURBANCE,
        suite=suite,  # type: ignore[arg-type]
        action_noise=action_noise,
        delays=tuple(delays),
    )
    return {
        "task": task,
        "gain": list(cal.gain),
        "errors": {str(d): cal.errors[d] for d in delays},
        "episodes": episodes,
    }


@dataclass(frozen=True)
class RollforwardErrorConfig:
    """How far VLASH's roll-forward is from where the arm really is, per state dim."""

    tasks: tuple[str, ...] = ("goalie", "balance", "catch")  # vlash.sim.tasks tasks
    suite: str = "dynamics"  # the sim suite (kinematic, dynamics)
    action_kind: str = "absolute"  # delta or absolute
    delays: tuple[int, ...] = (1, 2, 4)  # the Δ values, in ticks
    episodes: int = 128  # expert demos per task
    action_noise: float = 0.1  # noise on the expert's actions
    json: str | None = None  # write results here


def main(argv: list[str] | None = None) -> int:
    args = parse(RollforwardErrorConfig, argv, prog="python -m vlash.bench.rollforward_error")
    delays = list(args.delays)
    rows = [
        measure(t, args.suite, args.action_kind, delays, args.episodes, args.action_noise)
        for t in args.tasks
    ]
    names = ["q1", "q2", "q1_dot", "q2_dot"] if args.suite == "dynamics" else ["q1", "q2"]
    for r in rows:
        print(
            f"\n{r['task']} ({args.suite}, {args.action_kind}), fitted gain {np.round(r['gain'], 3).tolist()}:"
        )
        body = [
            {"delay": d, "estimator": est, **dict(zip(names, errs, strict=True))}
            for d, by in r["errors"].items()
            for est, errs in by.items()
            if est in ("none", "space", "fitted")
        ]
        cols = [("delay", "Δ"), ("estimator", "estimator"), *((n, n) for n in names)]
        print(table(body, cols, digits=2))
    if args.json:
        write_json(
            args.json,
            {
                "config": dataclasses.asdict(args),
                "machine": machine(),
                "state_dims": names,
                "results": rows,
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
