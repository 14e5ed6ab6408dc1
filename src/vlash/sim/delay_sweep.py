"""How the scripted experts degrade with inference delay (a quick measurement, not a test).

    python -m vlash.sim.delay_sweep --num-envs 1024

For each task and action kind, run by the runtime engine under the simulated clock
(`vlash.sim.evaluate`): success in sync mode re-planning every tick (d0) and executing
K = 4 actions per chunk (K4), then with inference taking d = 1..4 ticks and K = d actions
per chunk (the benchmark protocol), in naive mode (chunk planned from a d-tick-old
observation, its first d actions skipped) and in vlash mode (robot state rolled forward
over the pending actions, the expert predicting the world d ticks past the observation:
the best an execution-time-aware policy can do).
"""

from __future__ import annotations

import argparse
import time

from vlash.sim import tasks as _tasks
from vlash.sim.evaluate import success_rate


def sweep(name: str, kind: str, num_envs: int, seed: int, delays=(1, 2, 3, 4), open_loop: int = 4):
    """Success rates; columns d0, K<open_loop>, naive<d>, vlash<d> (K = d)."""
    task = _tasks.make_task(name, num_envs, action_kind=kind, seed=seed)
    expert = _tasks.make_expert(task)
    row = {"d0": success_rate(task, expert, mode="sync", execution_horizon=1)}
    row[f"K{open_loop}"] = success_rate(task, expert, mode="sync", execution_horizon=open_loop)
    for mode in ("naive", "vlash"):
        for d in delays:
            expert.lead = d if mode == "vlash" else 0
            row[f"{mode}{d}"] = success_rate(task, expert, mode=mode, delay=d, execution_horizon=d)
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
