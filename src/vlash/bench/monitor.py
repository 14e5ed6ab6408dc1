"""How often the roll-forward monitor is right when it speaks: its false-alarm rate on correct
action spaces and its detection rate on wrong ones, measured, per monitor rule.

    python -m vlash.bench.monitor --json docs/results/bench_monitor.json
    python -m vlash.bench.monitor --quick            # 2 seeds, one task: a smoke run

Each run is one robot's session: `--episodes` episodes back to back of one env of a
`vlash.sim.tasks` task (each from rest), its scripted expert planning with the delay as its
lead, driven by the engine in VLASH mode at a fixed delay Δ; the monitor judges every
rolled-forward state at the tick it was made for, over the session's stream of checks.

Correct spaces, per suite and action kind:
- kinematic (speed-limited joints): the task's own space (delta: the sum of the deltas;
  absolute: the last target), exact for the expert's speed-limited path;
- dynamics (PD servo with inertia, PI's action noise 0.1, state [q, q̇]): the space
  `vlash.core.calibrate` fits from 32 expert demos (the gains of a lagging servo, the
  delta scales), what a user runs after `vlash calibrate`.

Wrong spaces: the correct one with every driven dim's scale times 10, 0.1, -1 (a flipped
sign) and 57.3 (degrees read as radians).

The checks of every run are recorded once and replayed under each rule (`RULES`), so the
rules are compared on the same rollouts. A session is an alarm when its rule warned at all;
a session whose first chunk already failed (the wrong state drove the expert's IK out of its
domain: a NaN chunk, which stops a run with an error) has no check to judge and is counted
apart (`stopped_before_a_check`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from vlash.cli_args import parse, usage_error
from vlash.core.action_space import ActionSpace
from vlash.report import machine, table, write_json
from vlash.runtime.monitor import MonitorConfig, RollForwardMonitor
from vlash.runtime.timeline import RollForwardCheck, Timeline

RULES: dict[str, MonitorConfig] = {
    "first_3": MonitorConfig(persist=1, loud=1.0, motion_floor=0.0),
    "median_10": MonitorConfig(motion_floor=0.0),
    "default": MonitorConfig(),
}
"""first_3: the monitor before this benchmark (warn when the pooled error of the last 20
checks exceeds 1 from the third check on); median_10: the median per-check error of the last
20 checks above 1 once there are 10, with the pooled one above 1 too, or the pooled one above
10 from the third check; default (MonitorConfig()): median_10 with each window's motion
floored at the run's rms motion (a still arm is not judged by its noise)."""

WRONG = {"x10": 10.0, "x0.1": 0.1, "sign": -1.0, "degrees": 57.2958}
"""Wrong units: every driven dim's scale multiplied by this."""

ACTION_NOISE = {"kinematic": 0.0, "dynamics": 0.1}
SILENT = MonitorConfig(threshold=1e300, loud=1e300)


def correct_space(task_name: str, suite: str, kind: str, seed: int) -> ActionSpace:
    """The space a user would run with: the task's own (kinematic), calibrated on the
    expert's demos (dynamics)."""
    from vlash.bench.delays_train import DISTURBANCE
    from vlash.sim import demos, tasks

    space = tasks.make_task(task_name, 1, action_kind=kind, suite=suite).action_space  # type: ignore[arg-type]
    if suite == "kinematic":
        return space
    return demos.expert_calibration(
        task_name,
        32,
        kind,  # type: ignore[arg-type]
        seed + 1000,  # demos the evaluated episodes are not
        DISTURBANCE,
        suite=suite,  # type: ignore[arg-type]
        action_noise=ACTION_NOISE[suite],
    ).fitted


def wrong_space(space: ActionSpace, factor: float) -> ActionSpace:
    scale = np.ones(space.action_dim) if space.scale is None else np.array(space.scale)
    return space.with_units(scale=tuple(float(v) for v in scale * factor))


def record_checks(
    task_name: str, suite: str, kind: str, space: ActionSpace, delay: int, seed: int
) -> tuple[list[RollForwardCheck], tuple[int, ...], bool]:
    """One VLASH episode of the expert under `space`, from rest; (its roll-forward checks,
    the judged dims, success)."""
    from vlash.bench.delays_train import DISTURBANCE
    from vlash.runtime.clock import SimClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.errors import ChunkError
    from vlash.runtime.workers import SimulatedDelayWorker
    from vlash.sim import tasks

    task = tasks.make_task(
        task_name,
        1,
        action_kind=kind,  # type: ignore[arg-type]
        seed=seed,
        disturbance=DISTURBANCE,
        suite=suite,  # type: ignore[arg-type]
        action_noise=ACTION_NOISE[suite],
    )
    expert = tasks.make_expert(task)
    expert.lead = delay
    expert._action_space = space  # the space the engine rolls forward with
    engine = Engine(
        task,
        SimulatedDelayWorker(expert, delay),
        EngineConfig(
            mode="vlash",
            execution_horizon=max(delay, 1),
            record_states=False,
            monitor=SILENT,  # records the checks; the rules judge them in `replay`
        ),
        SimClock(fps=1.0 / task.config.dt),
    )
    try:
        engine.run(task.config.episode_steps + 1, seed=seed)
        ok = bool(task.success()[0])
    except ChunkError:  # a wrong state can drive the planner's IK out of its domain
        ok = False
    tl = engine.timeline
    assert tl is not None
    return tl.rollforward_checks, tl.rollforward_dims, ok


def record_session(
    task_name: str,
    suite: str,
    kind: str,
    space: ActionSpace,
    delay: int,
    session: int,
    episodes: int,
) -> tuple[list[RollForwardCheck], tuple[int, ...], float]:
    """`episodes` episodes back to back, as one robot's session (each starts from rest):
    their checks in one stream (ticks numbered on), the judged dims, the success rate."""
    stream: list[RollForwardCheck] = []
    dims: tuple[int, ...] = ()
    wins = []
    for e in range(episodes):
        checks, dims, ok = record_checks(
            task_name, suite, kind, space, delay, session * episodes + e
        )
        offset = stream[-1].tick + 1 if stream else 0
        stream += [
            dataclasses.replace(c, tick=c.tick + offset, start_tick=c.start_tick + offset)
            for c in checks
        ]
        wins.append(ok)
    return stream, dims, float(np.mean(wins))


def replay(
    checks: list[RollForwardCheck], dims: tuple[int, ...], rule: MonitorConfig, space: ActionSpace
) -> int | None:
    """The tick at which `rule` first warned on `checks`, None if it stayed silent."""
    tl = Timeline(mode="vlash", period_s=1.0, real_time=False, execution_horizon=1, horizon=1)
    mon = RollForwardMonitor(dataclasses.replace(rule, dims=dims), space, tl, quiet=True)
    for check in checks:
        mon.replay([check])
        if tl.rollforward_warning is not None:
            return check.tick
    return None


def cases(
    tasks: list[str], suites: list[str], kinds: list[str], delays: list[int], sessions: int
) -> Iterator[dict[str, Any]]:
    for task in tasks:
        for suite in suites:
            for kind in kinds:
                right = correct_space(task, suite, kind, 0)
                spaces = {"correct": right} | {
                    name: wrong_space(right, f) for name, f in WRONG.items()
                }
                for name, space in spaces.items():
                    for delay in delays:
                        for session in range(sessions):
                            yield {
                                "task": task,
                                "suite": suite,
                                "action_kind": kind,
                                "space": name,
                                "delay": delay,
                                "session": session,
                                "_space": space,
                            }


def measure(
    tasks: list[str],
    suites: list[str],
    kinds: list[str],
    delays: list[int],
    sessions: int,
    episodes: int,
) -> list[dict[str, Any]]:
    todo = list(cases(tasks, suites, kinds, delays, sessions))
    runs = []
    for case in tqdm(todo, desc="monitor runs"):
        space = case.pop("_space")
        checks, dims, success = record_session(
            case["task"],
            case["suite"],
            case["action_kind"],
            space,
            case["delay"],
            case["session"],
            episodes,
        )
        row = {**case, "checks": len(checks), "ticks": checks[-1].tick if checks else 0}
        row["success_rate"] = success
        for rule_name, rule in RULES.items():
            row[f"alarm_tick_{rule_name}"] = replay(checks, dims, rule, space)
        runs.append(row)
    return runs


def summarize(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (suite, action kind, space) and rule: the fraction of sessions that warned (on the
    correct space: the false-alarm rate; on a wrong one: the detection rate)."""
    out = []
    groups = sorted({(r["suite"], r["action_kind"], r["space"]) for r in runs})
    for suite, kind, space in groups:
        rows = [
            r for r in runs if (r["suite"], r["action_kind"], r["space"]) == (suite, kind, space)
        ]
        judged = [r for r in rows if r["checks"] > 0]
        for rule in RULES:
            alarms = [r[f"alarm_tick_{rule}"] is not None for r in judged]
            ticks = [r[f"alarm_tick_{rule}"] for r in judged if r[f"alarm_tick_{rule}"] is not None]
            out.append(
                {
                    "suite": suite,
                    "action_kind": kind,
                    "space": space,
                    "rule": rule,
                    "runs": len(judged),
                    "stopped_before_a_check": len(rows) - len(judged),
                    "alarm_rate": float(np.mean(alarms)) if alarms else None,
                    "median_alarm_tick": float(np.median(ticks)) if ticks else None,
                }
            )
    return out


@dataclass(frozen=True)
class MonitorBenchConfig:
    """The roll-forward monitor's false-alarm and detection rates, per monitor rule."""

    tasks: tuple[str, ...] = ("goalie", "catch", "balance")  # vlash.sim.tasks tasks
    suites: tuple[str, ...] = ("kinematic", "dynamics")  # sim suites
    action_kinds: tuple[str, ...] = ("delta", "absolute")  # action kinds
    delays: tuple[int, ...] = (1, 2, 4)  # the Δ values, in ticks
    sessions: int = 4  # robot sessions per case
    episodes: int = 8  # episodes per session
    quick: bool = False  # goalie, 1 session, Δ 1 and 4
    json: str | None = None  # write results here


def main(argv: list[str] | None = None) -> int:
    prog = "python -m vlash.bench.monitor"
    args = parse(MonitorBenchConfig, argv, prog=prog)
    for name in ("tasks", "suites", "action_kinds", "delays"):
        if not getattr(args, name):
            raise usage_error(prog, f"--{name}: expected at least one argument")
    if args.quick:
        args = dataclasses.replace(args, tasks=("goalie",), sessions=1, delays=(1, 4))
    t0 = time.perf_counter()
    runs = measure(
        list(args.tasks),
        list(args.suites),
        list(args.action_kinds),
        list(args.delays),
        args.sessions,
        args.episodes,
    )
    summary = summarize(runs)
    wall = time.perf_counter() - t0
    shown = [
        {**s, "warned": "n/a" if s["alarm_rate"] is None else f"{100 * s['alarm_rate']:.1f} %"}
        for s in summary
    ]
    cols = [("suite", "suite"), ("action_kind", "actions"), ("space", "space")]
    cols += [("rule", "rule"), ("runs", "runs"), ("stopped_before_a_check", "stopped")]
    cols += [("warned", "warned")]
    print(table(shown, cols))
    print(f"{len(runs)} runs in {wall:.0f} s")
    if args.json:
        write_json(
            args.json,
            {
                "config": {
                    **dataclasses.asdict(args),
                    "wrong": WRONG,
                    "action_noise": ACTION_NOISE,
                },
                "rules": {k: dataclasses.asdict(v) for k, v in RULES.items()},
                "machine": machine(),
                "wall_s": wall,
                "summary": summary,
                "runs": runs,
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
