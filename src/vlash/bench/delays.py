"""`vlash bench delays`: success vs inference delay on the dynamic-task suite.

The VLASH paper's Kinetix protocol on our five tasks (20 Hz, delta actions, disturbance
`--disturbance`, default `vlash.bench.delays_train.DISTURBANCE`), every rollout executed by
the runtime engine under the batched simulated clock (inference takes exactly Δ ticks;
`vlash.sim.evaluate`):

    panel "delay":   Δ in 0..4 with execution horizon K = max(Δ, 1)
    panel "horizon": K in 1..7 at Δ = 1

Methods (`METHODS`: the one place that maps a method to an engine mode and a policy):

    sync              engine sync at Δ = 0, same K (the upper bound), plain checkpoint
    naive             engine naive: chunk from the observation at request time, its first
                      Δ actions skipped, plain checkpoint
    rtc               engine rtc: exact RTC (prefix weights, β = 5, VJP through the
                      denoiser), plain checkpoint
    bid               engine rtc timing, the policy's BID selection (16 samples, backward
                      loss), plain checkpoint
    vlash             engine vlash: robot state rolled forward over the Δ pending actions,
                      world part as observed, checkpoint trained with offsets (Δmax = 4)
    vlash_no_offsets  engine vlash with the plain checkpoint (the ablation)

Checkpoints come from `python -m vlash.bench.delays_train` (see there). Writes
`<out>/delays.{csv,json,png}`; `--json FILE` also writes the JSON there. Points run in
`--jobs` processes (1 torch thread each) and are appended to `<out>/delays.partial.jsonl`
as they finish; `--resume` reuses them (a long sweep can be continued). Every point uses
the same seeds, so all methods face the same initial states and disturbances.
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vlash.report import machine, write_json
from vlash.runtime.modes import ModeName
from vlash.sim import sweep_report as _report
from vlash.sim.sweep_report import ci95, task_means

__all__ = ["ci95", "grid", "lookup", "main", "plot", "summary", "task_means"]

HORIZON = 8
DELAYS = (0, 1, 2, 3, 4)
HORIZONS = (1, 2, 3, 4, 5, 6, 7)
HORIZON_PANEL_DELAY = 1


@dataclass(frozen=True)
class Method:
    mode: ModeName
    """engine mode"""
    variant: str
    """checkpoint variant (vlash.bench.delays_train.VARIANTS)"""
    rtc_method: str = "guided"
    """how the policy uses RTC guidance (rtc mode only): guided | bid"""

    def max_execution_horizon(self, delay: int, horizon: int = HORIZON) -> int:
        """Largest K this method can run at delay Δ: naive/rtc execute indices Δ..Δ+K-1."""
        return horizon - delay if self.mode in ("naive", "rtc") else horizon


METHODS: dict[str, Method] = {
    "sync": Method("sync", "plain"),
    "naive": Method("naive", "plain"),
    "rtc": Method("rtc", "plain", "guided"),
    "bid": Method("rtc", "plain", "bid"),
    "vlash": Method("vlash", "offsets"),
    "vlash_no_offsets": Method("vlash", "plain"),
}


def method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods: {list(METHODS)}")
    return METHODS[name]


def grid(
    methods: list[str], delays: list[int], horizons: list[int], horizon_delay: int
) -> list[tuple[str, int, int]]:
    """Unique (method, Δ, K) points of both panels. Sync always runs at Δ = 0 with the
    panel's K. Raises if a point cannot run, listing the valid K."""
    points: list[tuple[str, int, int]] = []
    wanted = [(d, max(d, 1)) for d in delays] + [(horizon_delay, k) for k in horizons]
    for name in methods:
        m = method(name)
        for d, k in wanted:
            d = 0 if m.mode == "sync" else d
            kmax = m.max_execution_horizon(d)
            if not 1 <= k <= kmax:
                raise ValueError(
                    f"method {name} cannot run K={k} at Δ={d} with H={HORIZON}: "
                    f"valid K: 1..{kmax} (K <= H - Δ for naive/rtc/bid, K <= H otherwise)"
                )
            if (name, d, k) not in points:
                points.append((name, d, k))
    return points


SHIPPED_CHECKPOINTS = Path(__file__).resolve().parent.parent / "assets" / "delays"
"""The ten checkpoints of the default suite (disturbance 0.25), shipped as package data so
the sweep runs on a fresh install; `python -m vlash.bench.delays_train` reproduces them."""


class PolicyCache:
    """Loads each (task, variant, rtc_method) checkpoint once; refuses one whose demos were
    recorded at another disturbance than the sweep runs at.

    checkpoints: a directory of `<task>-delta-<variant>` checkpoints; None: the training
    cache (`vlash.bench.delays_train.DEFAULT_OUT`) where it has the checkpoint, else the
    shipped one (`SHIPPED_CHECKPOINTS`)."""

    def __init__(self, checkpoints: str | Path | None, disturbance: float | None = None):
        from vlash.bench.delays_train import DEFAULT_OUT, DISTURBANCE

        self.roots = (
            [Path(checkpoints)] if checkpoints else [Path(DEFAULT_OUT), SHIPPED_CHECKPOINTS]
        )
        self.disturbance = DISTURBANCE if disturbance is None else float(disturbance)
        self._cache: dict[tuple[str, str, str], Any] = {}
        self.paths: dict[tuple[str, str], Path] = {}
        """(task, variant) -> the directory it was loaded from."""

    def get(self, task: str, m: Method, action_kind: str = "delta"):
        from vlash.bench.delays_train import checkpoint_dir, checkpoint_disturbance
        from vlash.policies import pretrained

        key = (task, m.variant, m.rtc_method)
        if key not in self._cache:
            candidates = [checkpoint_dir(r, task, m.variant, action_kind) for r in self.roots]
            path = next((c for c in candidates if pretrained.is_checkpoint(c)), candidates[0])
            if not pretrained.is_checkpoint(path):
                raise FileNotFoundError(
                    f"no checkpoint {' or '.join(map(str, candidates))}; train it with: "
                    f"python -m vlash.bench.delays_train --tasks {task} --variants {m.variant} "
                    f"--out {self.roots[0]} --disturbance {self.disturbance}"
                )
            self.paths[(task, m.variant)] = path
            policy, meta = pretrained.load(
                path, task=task, action_kind=action_kind, rtc_method=m.rtc_method
            )
            trained_at = checkpoint_disturbance(meta)
            if trained_at != self.disturbance:
                raise ValueError(
                    f"{path} was trained on demos at disturbance {trained_at} but the sweep "
                    f"runs at {self.disturbance}: pass --disturbance {trained_at}, or train a "
                    "matching cache with: python -m vlash.bench.delays_train --disturbance "
                    f"{self.disturbance} --out DIR"
                )
            self._cache[key] = (policy, meta)
        return self._cache[key]


def evaluate_point(
    task_name: str, name: str, delay: int, k: int, n: int, policies: PolicyCache, seed: int = 0
) -> dict[str, Any]:
    """One point: success of `name` on `n` rollouts of `task_name` (seeded: every method
    faces the same initial states and disturbances)."""
    from vlash.sim import tasks as _tasks
    from vlash.sim.evaluate import run_engine

    m = method(name)
    policy, meta = policies.get(task_name, m)
    policy.generator.manual_seed(seed + 1)
    task = _tasks.make_task(
        task_name, n, action_kind="delta", seed=seed, disturbance=policies.disturbance
    )
    offsets = meta.trained_offsets if name == "vlash" else None
    start = time.perf_counter()
    success, tl = run_engine(
        task,
        policy,
        mode=m.mode,
        delay=delay,
        execution_horizon=k,
        seed=seed,
        trained_offsets=offsets,
    )
    wall = time.perf_counter() - start
    p = float(success.mean())
    return {
        "task": task_name,
        "method": name,
        "delay": delay,
        "horizon": k,
        "success_rate": p,
        "ci95": ci95(p, n),
        "n": n,
        "disturbance": policies.disturbance,
        "env_steps": n * len(tl.ticks),
        "policy_calls": len(tl.inferences),
        "wall_s": wall,
    }


_WORKER_POLICIES: PolicyCache | None = None


def _init_worker(checkpoints: str, disturbance: float) -> None:
    """Per process: one torch thread, one policy cache."""
    import torch

    global _WORKER_POLICIES
    torch.set_num_threads(1)
    _WORKER_POLICIES = PolicyCache(checkpoints, disturbance)


def _point(item: tuple[str, str, int, int], n: int, seed: int) -> dict[str, Any]:
    task, name, d, k = item
    assert _WORKER_POLICIES is not None
    return evaluate_point(task, name, d, k, n, _WORKER_POLICIES, seed)


def lookup(results: list[dict], task: str, name: str, delay: int, k: int) -> dict | None:
    return _report.lookup(results, task, name, delay, k, sync=METHODS[name].mode == "sync")


def plot(results: list[dict], path: Path, tasks: list[str], methods: list[str], cfg) -> Path:
    return _report.plot(
        results,
        path,
        tasks,
        methods,
        delays=cfg.delays,
        horizon_delay=cfg.horizon_delay,
        max_horizon=HORIZON,
        title=f"vlash bench delays: H={HORIZON}, {cfg.n} rollouts per point, 95% CI bands",
        sync=[m for m in methods if METHODS[m].mode == "sync"],
    )


def summary(results: list[dict], cfg) -> dict[str, Any]:
    """The issue's targets, averaged over tasks."""

    def get(name, d):
        r = lookup(results, "mean", name, d, max(d, 1))
        return None if r is None else r["success_rate"]

    out: dict[str, Any] = {}
    dmax = max(cfg.delays)
    v, nv, r = get("vlash", dmax), get("naive", dmax), get("rtc", dmax)
    if v is not None and nv is not None:
        out[f"vlash_minus_naive_at_delay_{dmax}"] = v - nv
        out["target_vlash_ge_naive_plus_0.25"] = bool(v - nv >= 0.25)
    if r is not None and v is not None and nv is not None:
        out["target_rtc_between"] = bool(nv <= r <= v)
    gaps = []
    for d in cfg.delays:
        if d <= 2 and get("vlash", d) is not None and get("sync", d) is not None:
            gaps.append(get("sync", d) - get("vlash", d))
    if gaps:
        out["max_sync_minus_vlash_delay_le_2"] = max(gaps)
        out["target_vlash_within_0.05_of_sync"] = bool(max(gaps) <= 0.05)
    return out


def main(argv: list[str] | None = None) -> int:
    from vlash.bench.delays_train import DEFAULT_OUT, DISTURBANCE
    from vlash.sim import tasks as _tasks

    p = argparse.ArgumentParser(prog="vlash bench delays", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="64 rollouts per point, K in 2,4,7")
    p.add_argument("--n", type=int, default=None, help="rollouts per point (default 1024)")
    p.add_argument("--tasks", nargs="*", default=None, help=f"default: {sorted(_tasks.TASKS)}")
    p.add_argument("--methods", nargs="*", default=None, help=f"default: {list(METHODS)}")
    p.add_argument("--delays", nargs="*", type=int, default=list(DELAYS))
    p.add_argument("--horizons", nargs="*", type=int, default=None)
    p.add_argument("--horizon-delay", type=int, default=HORIZON_PANEL_DELAY)
    p.add_argument(
        "--checkpoints",
        default=None,
        help=f"checkpoint directory (default: {DEFAULT_OUT} where it has a checkpoint, "
        "else the shipped ones)",
    )
    p.add_argument(
        "--disturbance",
        type=float,
        default=DISTURBANCE,
        help="task disturbance level; must match the checkpoints' demos",
    )
    p.add_argument("--out", default="outputs/delays")
    p.add_argument("--json", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2, help="worker processes (1 torch thread each)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="reuse the points already in <out>/delays.partial.jsonl (same n) and run the rest",
    )
    cfg = p.parse_args(argv)
    cfg.n = cfg.n or (64 if cfg.quick else 1024)
    cfg.horizons = (
        cfg.horizons if cfg.horizons is not None else ([2, 4, 7] if cfg.quick else list(HORIZONS))
    )
    tasks = cfg.tasks or sorted(_tasks.TASKS)
    methods = cfg.methods or list(METHODS)
    try:
        for t in tasks:
            _tasks.task_classes(t)
        for name in methods:
            method(name)
        if any(d < 0 for d in cfg.delays) or cfg.horizon_delay < 0:
            raise ValueError("delays must be >= 0")
        if cfg.n < 1 or cfg.jobs < 1:
            raise ValueError("--n and --jobs must be >= 1")
        if cfg.disturbance < 0:
            raise ValueError("--disturbance must be >= 0")
        points = grid(methods, cfg.delays, cfg.horizons, cfg.horizon_delay)
        policies = PolicyCache(cfg.checkpoints, cfg.disturbance)
        for t in tasks:  # fail before running anything if a checkpoint is missing or wrong
            for name in methods:
                policies.get(t, method(name))
    except (ValueError, FileNotFoundError) as e:
        p.error(str(e))

    import json

    from tqdm import tqdm

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    partial = out / "delays.partial.jsonl"
    results: list[dict] = []
    if cfg.resume and partial.is_file():
        for line in partial.read_text().splitlines():
            r = json.loads(line)
            same = r["n"] == cfg.n and r.get("disturbance", 1.0) == cfg.disturbance
            if same and r["task"] in tasks and r["method"] in methods:
                results.append(r)
    elif partial.exists():
        partial.unlink()
    done = {(r["task"], r["method"], r["delay"], r["horizon"]) for r in results}
    items = [(t, name, d, k) for t in tasks for name, d, k in points if (t, name, d, k) not in done]
    results = [r for r in results if (r["method"], r["delay"], r["horizon"]) in set(points)]
    resumed = len(results)
    fresh: list[dict] = []
    log = partial.open("a")

    def record(r: dict) -> None:
        results.append(r)
        fresh.append(r)
        log.write(json.dumps(r) + "\n")
        log.flush()

    start = time.perf_counter()
    bar = tqdm(total=len(items), desc=f"bench delays (jobs={cfg.jobs})", unit="pt")
    if cfg.jobs <= 1:
        _init_worker(cfg.checkpoints, cfg.disturbance)
        for item in items:
            bar.set_postfix_str("{} {} Δ={} K={}".format(*item))
            record(_point(item, cfg.n, cfg.seed))
            bar.update()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(
            cfg.jobs,
            mp_context=mp.get_context("spawn"),
            initializer=_init_worker,
            initargs=(cfg.checkpoints, cfg.disturbance),
        ) as pool:
            futures = [pool.submit(_point, item, cfg.n, cfg.seed) for item in items]
            for fut in futures:
                record(fut.result())
                r = results[-1]
                bar.set_postfix_str(f"{r['task']} {r['method']} Δ={r['delay']} K={r['horizon']}")
                bar.update()
    bar.close()
    log.close()
    wall = time.perf_counter() - start
    means = task_means(results)
    everything = results + means
    env_steps = sum(r["env_steps"] for r in fresh)
    calls = sum(r["policy_calls"] for r in fresh)
    throughput = {
        "note": "points run by this invocation only (resumed points excluded)",
        "points": len(fresh),
        "resumed_points": resumed,
        "wall_s": wall,
        "env_steps": env_steps,
        "env_steps_per_s": env_steps / max(wall, 1e-9),
        "policy_calls": calls,
        "policy_calls_per_s": calls / max(wall, 1e-9),
        "policy_queries_per_s": sum(r["policy_calls"] * r["n"] for r in fresh) / max(wall, 1e-9),
    }
    keys = ["task", "method", "delay", "horizon", "success_rate", "ci95", "n"]
    with open(out / "delays.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(everything)
    png = plot(everything, out / "delays.png", tasks, methods, cfg)
    targets = summary(everything, cfg)
    payload = {
        "config": {
            "n": cfg.n,
            "tasks": tasks,
            "methods": methods,
            "delays": cfg.delays,
            "horizons": cfg.horizons,
            "horizon_delay": cfg.horizon_delay,
            "quick": cfg.quick,
            "seed": cfg.seed,
            "disturbance": cfg.disturbance,
            "H": HORIZON,
            "action_kind": "delta",
            "checkpoints": {
                f"{t}/{m}": policies.get(t, method(m))[1].to_dict()["training"]
                for t in tasks
                for m in ("naive", "vlash")
                if m in methods
            },
            "checkpoint_dirs": {f"{t}/{v}": str(path) for (t, v), path in policies.paths.items()},
        },
        "methods": {k: v.__dict__ for k, v in METHODS.items() if k in methods},
        "machine": machine(),
        "throughput": throughput,
        "targets": targets,
        "results": everything,
    }
    write_json(out / "delays.json", payload)
    if cfg.json:
        write_json(cfg.json, payload)
    for panel, text in _report.panel_tables(
        everything,
        methods,
        delays=cfg.delays,
        horizon_delay=cfg.horizon_delay,
        max_horizon=HORIZON,
        sync=[m for m in methods if METHODS[m].mode == "sync"],
    ):
        print(f"\nmean over {len(tasks)} tasks, panel {panel}, n={cfg.n} per task:")
        print(text)
    print(
        f"\n{throughput['env_steps_per_s']:.0f} env steps/s, "
        f"{throughput['policy_calls_per_s']:.2f} batched policy calls/s "
        f"({throughput['policy_queries_per_s']:.0f} per-env queries/s), wall {wall:.1f} s"
    )
    print("targets:", targets)
    print(f"wrote {out / 'delays.csv'}, {out / 'delays.json'}, {png}")
    return 0
