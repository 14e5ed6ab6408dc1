"""How the scripted experts degrade with inference delay: the ceiling of each method.

    python -m vlash.sim.delay_sweep --num_envs 1024 --disturbance 0.25 [--json FILE]
    python -m vlash.sim.delay_sweep --suite dynamics --action_noise 0.1 --simulator ...

For each task and action kind, run by the runtime engine under the simulated clock
(`vlash.sim.evaluate`), with the benchmark's protocol (inference takes Δ ticks, K = max(Δ,1)
actions per chunk):

    sync<K>      sync mode, K actions per chunk (the robot waits for inference)
    naive<Δ>     chunk planned from a Δ-tick-old observation, its first Δ actions skipped
    state<Δ>     vlash mode with an expert that ignores the delay: robot state rolled
                 forward, the world treated as if it were still as observed (what a policy
                 trained without offsets does with the future state)
    vlash<Δ>     vlash mode with an expert that also predicts the world Δ ticks past the
                 observation (`lead`): the best an execution-time-aware policy can do
    vsim<Δ>      (--simulator) vlash<Δ> with the robot state rolled forward by a copy of
                 the simulator with its own action noise (`vlash.sim.rollforward`, the
                 paper's Kinetix variant) instead of the action-space arithmetic
    rf_vlash<Δ>, rf_vsim<Δ>   (--simulator) how wrong each roll-forward was: the engine's
                 monitor's rms error / rms motion of the joint positions (0 exact, 1 as
                 wrong as not rolling forward)

--suite picks the arm model (kinematic | dynamics, `vlash.sim.arm`), --action_noise the
env's noise on every command (PI's protocol: 0.1; units in `vlash.sim.tasks.base`),
--experts the number of expert variants (env b runs variant b % N).

The gap sync - vlash at a delay is what no policy with that observation can recover: the
world's unpredictable part. It sets the disturbance level of `vlash bench delays`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any

from vlash.cli_args import option, parse
from vlash.report import machine, write_json
from vlash.runtime.timeline import rollforward_relative_error
from vlash.sim import tasks as _tasks
from vlash.sim.evaluate import run_engine, success_rate
from vlash.sim.rollforward import SimulatorRollForward
from vlash.sim.tasks.base import ActionKind, Suite


def sweep(
    name: str,
    kind: ActionKind,
    num_envs: int,
    seed: int,
    delays=(1, 2, 3, 4),
    disturbance: float = 1.0,
    suite: Suite = "kinematic",
    action_noise: float = 0.0,
    experts: int = 1,
    simulator: bool = False,
) -> dict[str, float]:
    """Success rates keyed sync<K>, naive<Δ>, state<Δ>, vlash<Δ> (and vsim<Δ> with
    `simulator`), K = max(Δ,1)."""
    task = _tasks.make_task(
        name,
        num_envs,
        action_kind=kind,
        seed=seed,
        disturbance=disturbance,
        suite=suite,
        action_noise=action_noise,
    )
    expert = _tasks.make_expert(task, experts=experts)
    row = {}
    for k in sorted({max(d, 1) for d in (0, *delays)}):
        row[f"sync{k}"] = success_rate(task, expert, mode="sync", execution_horizon=k)
    for d in delays:
        for col, mode, lead in (
            ("naive", "naive", 0),
            ("state", "vlash", 0),
            ("vlash", "vlash", d),
        ):
            expert.lead = lead
            row[f"{col}{d}"] = success_rate(
                task, expert, mode=mode, delay=d, execution_horizon=max(d, 1)
            )
        if simulator:
            expert.lead = d
            for col, estimator in (
                ("vlash", None),
                ("vsim", SimulatorRollForward(task, seed=seed + 1)),
            ):
                success, timeline = run_engine(
                    task,
                    expert,
                    mode="vlash",
                    delay=d,
                    execution_horizon=max(d, 1),
                    estimator=estimator,
                )
                row[f"{col}{d}"] = float(success.mean())
                rel = rollforward_relative_error(timeline.rollforward_checks)
                row[f"rf_{col}{d}"] = float("nan") if rel is None else float(rel[:2].mean())
    expert.lead = 0
    return row


@dataclass(frozen=True)
class DelaySweepConfig:
    """How the scripted experts degrade with inference delay: the ceiling of each method."""

    num_envs: int = 1024  # environments per task and action kind
    seed: int = 0  # the tasks' seed
    disturbance: float = 1.0  # the tasks' disturbance level
    tasks: tuple[str, ...] = option(
        tuple(sorted(_tasks.TASKS)),
        help=f"the tasks to sweep (valid: {' '.join(sorted(_tasks.TASKS))})",
    )
    kinds: tuple[ActionKind, ...] = ("delta", "absolute")  # the action kinds to sweep
    suite: Suite = "kinematic"  # the arm model (vlash.sim.arm)
    action_noise: float = 0.0  # the env's noise on every command (PI's protocol: 0.1)
    experts: int = 1  # expert variants (env b runs variant b mod N)
    simulator: bool = False  # add vsim<Δ>: vlash with a simulator copy
    json: str | None = None  # write the results here


def main(argv: list[str] | None = None) -> int:
    args = parse(DelaySweepConfig, argv, prog="python -m vlash.sim.delay_sweep")
    # the analytic roll-forward is knowingly approximate under dynamics: its error is measured
    # (rf_* columns), not warned about on every run
    logging.getLogger("vlash.runtime.monitor").setLevel(logging.ERROR)
    for name in args.tasks:
        _tasks.task_classes(name)
    header: list[str] = []
    rows: list[dict[str, Any]] = []
    tags: dict[str, Any] = {
        "suite": args.suite,
        "action_noise": args.action_noise,
        "experts": args.experts,
    }
    for kind in args.kinds:
        for name in args.tasks:
            start = time.perf_counter()
            row = sweep(
                name,
                kind,
                args.num_envs,
                args.seed,
                disturbance=args.disturbance,
                suite=args.suite,
                action_noise=args.action_noise,
                experts=args.experts,
                simulator=args.simulator,
            )
            rows.append({"task": name, "kind": kind, **tags, **row})
            if not header:
                header = list(row)
                print(f"{'task':14s} {'kind':8s} " + " ".join(f"{h:>7s}" for h in header))
            cells = " ".join(f"{row[h]:7.3f}" for h in header)
            print(
                f"{name:14s} {kind:8s} {cells}   ({time.perf_counter() - start:.1f}s)", flush=True
            )
        means = {h: sum(r[h] for r in rows if r["kind"] == kind) / len(args.tasks) for h in header}
        rows.append({"task": "mean", "kind": kind, **tags, **means})
        print(f"{'mean':14s} {kind:8s} " + " ".join(f"{means[h]:7.3f}" for h in header))
    if args.json:
        config = {k: v for k, v in dataclasses.asdict(args).items() if k != "json"}
        write_json(args.json, {"config": config, "machine": machine(), "results": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
