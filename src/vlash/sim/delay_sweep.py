"""How the scripted experts degrade with observation delay (a quick measurement, not a test).

    python -m vlash.sim.delay_sweep --num-envs 1024

For each task and action kind: success at zero delay (re-planning every tick), with the
chunk executed open-loop for K ticks, and with an observation 1..4 ticks old, both
"naive" (old state and world; skip the actions already in the past) and "aligned" (old
world, current robot state, world predicted forward by the delay: what an execution-time-
aware policy such as VLASH can at best do), each re-planning every tick and executing
K = delay actions per chunk (the benchmark protocol). See `vlash.sim.rollout`.
"""

from __future__ import annotations

import argparse
import time

from vlash.sim import rollout as _rollout
from vlash.sim import tasks as _tasks


def sweep(name: str, kind: str, num_envs: int, seed: int, delays=(1, 2, 3, 4), open_loop: int = 4):
    """Success rates; columns "<how><d>" re-plan every tick, "<how><d>K" execute K = d
    actions per chunk (the benchmark protocol K = max(delay, 1))."""
    task = _tasks.make_task(name, num_envs, action_kind=kind, seed=seed)
    expert = _tasks.make_expert(task)
    row = {"d0": _rollout.run_episode(task, expert).mean()}
    row[f"K{open_loop}"] = _rollout.run_episode(task, expert, execute=open_loop).mean()
    for execute_delay in (False, True):
        for how in ("naive", "aligned"):
            for d in delays:
                expert.lead = d if how == "aligned" else 0
                key = f"{how}{d}" + ("K" if execute_delay else "")
                row[key] = _rollout.run_episode(
                    task, expert, delay=d, execute=d if execute_delay else 1, alignment=how
                ).mean()
    expert.lead = 0
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tasks", nargs="*", default=sorted(_tasks.TASKS))
    parser.add_argument("--kinds", nargs="*", default=["delta", "absolute"])
    args = parser.parse_args()
    header = None
    for kind in args.kinds:
        for name in args.tasks:
            start = time.perf_counter()
            row = sweep(name, kind, args.num_envs, args.seed)
            if header is None:
                header = list(row)
                print(f"{'task':14s} {'kind':8s} " + " ".join(f"{h:>9s}" for h in header))
            cells = " ".join(f"{row[h]:9.3f}" for h in header)
            print(
                f"{name:14s} {kind:8s} {cells}   ({time.perf_counter() - start:.1f}s)", flush=True
            )


if __name__ == "__main__":
    main()
