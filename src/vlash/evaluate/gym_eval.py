"""`vlash eval`: success vs inference delay for a checkpoint on any gymnasium env.

    vlash eval --env gym_pusht/PushT-v0 --policy outputs/train/pusht --n 50
    vlash eval --env my_pkg.envs:make_env --env_kwargs '{"max_steps": 200}' --policy CKPT

The env is a gymnasium id (`--import` modules that register it) or ``module:factory``; the
policy any vlash checkpoint (`vlash.policies.pretrained.load`; its vlash.json action space,
units included, drives the roll-forward). Each point runs `--n` episodes as one
gymnasium.vector.SyncVectorEnv through the runtime engine under the simulated clock
(inference takes exactly Δ ticks); success is info["is_success"] at any step of an episode, or
`--success module:fn` (fn(info) -> bool or [n] bools); each point also reports the mean
episode return and, with `--metric module:fn` (fn(info) -> float or [n] floats), the mean of
each episode's metric at its last step. Panels and outputs are those of
`vlash bench delays` (`vlash.sim.sweep_report`): `<out>/eval.{csv,json,png}`, a table per panel.
Each point also reports the roll-forward monitor's worst relative error (`vlash.runtime.monitor`).
Methods are names of the shared registry (`vlash.runtime.methods`, as in `vlash bench delays`)
that run on one checkpoint: `EVAL_METHODS`. `--corrector DIR` (an A2C2 head, `vlash train
a2c2`) is the head of the A2C2 methods (`a2c2`, `vlash_a2c2`, `rtc_train_a2c2`: the one whose
mode the head was trained for); given alone it adds that method.
LeRobot's own simulators by their EnvConfig (`vlash eval --env.type=libero|pusht|aloha|...`):
`vlash.evaluate.lerobot_env`.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import importlib
import itertools
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlash.cli_args import option, parse, usage_error
from vlash.report import machine, write_json
from vlash.runtime import methods as _methods
from vlash.sim import sweep_report as _report

DELAYS = (0, 1, 2, 3, 4)
EVAL_METHODS = tuple(
    n
    for n, m in _methods.METHODS.items()
    if m.estimator == "analytic"
    and m.rtc_method == "guided"
    and m.rtc_mask == "soft"
    and n != "vlash_no_offsets"  # one checkpoint: vlash on a plain one is that ablation
)
"""Registry methods that run on the one `--policy` (its variant is the user's checkpoint):
the analytic roll-forward (or `--estimator`), RTC's guided soft mask."""
METHODS_WITHOUT_HEAD = tuple(n for n in EVAL_METHODS if not _methods.METHODS[n].corrector)
"""`EVAL_METHODS` without an A2C2 head: what `vlash eval --env.type` runs (no --corrector)."""


def resolve_callable(spec: str) -> Callable[..., Any]:
    """``module:attr`` -> the attribute (a factory or a function)."""
    module, sep, attr = spec.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"{spec!r} is not module:function")
    fn = getattr(importlib.import_module(module), attr, None)
    if not callable(fn):
        raise ValueError(f"{spec}: {attr!r} is not a callable in {module}")
    return fn


def env_factory(env: str, kwargs: dict[str, Any], imports: list[str]) -> Callable[[], Any]:
    """A no-argument env constructor for a gymnasium id or ``module:factory``."""
    for m in imports:
        importlib.import_module(m)
    if ":" in env and "/" not in env.partition(":")[0]:
        fn = resolve_callable(env)
        return lambda: fn(**kwargs)
    import gymnasium as gym

    namespace = env.split("/")[0] if "/" in env else None
    if namespace is not None and not any(k.startswith(namespace + "/") for k in gym.registry):
        # gymnasium does not import a namespace's package by itself (gym_pusht/...)
        with contextlib.suppress(ImportError):
            importlib.import_module(namespace)
    return lambda: gym.make(env, **kwargs)


def points(
    methods: list[str], delays: list[int], horizons: list[int], horizon_delay: int, horizon: int
) -> list[tuple[str, int, int]]:
    """Unique (method, Δ, K) of both panels. Sync runs at every Δ too: the robot holds for
    the Δ ticks of each inference, so delay costs it time, not alignment. Raises on an
    unknown method or a point that cannot run."""
    out: list[tuple[str, int, int]] = []
    wanted = [(d, max(d, 1)) for d in delays] + [(horizon_delay, k) for k in horizons]
    for name in methods:
        m = _methods.method(name, EVAL_METHODS)
        for d, k in wanted:
            kmax = m.max_execution_horizon(d, horizon)
            if not 1 <= k <= kmax:
                raise ValueError(
                    f"method {name} cannot run K={k} at Δ={d} with H={horizon}: valid K: 1..{kmax}"
                )
            if (name, d, k) not in out:
                out.append((name, d, k))
    return out


def run_point(
    robot: Any,
    policy: Any,
    meta: Any,
    mode: str,
    delay: int,
    k: int,
    *,
    seed: int,
    max_steps: int,
    estimator: Callable[..., Any] | None = None,
    corrector: Any = None,
) -> Any:
    """One episode batch of `robot` (a `GymRobot`) through the engine at (mode, Δ, K) under
    the simulated clock (inference takes exactly Δ ticks); returns the timeline. corrector:
    a per-tick corrector (A2C2) on top of the mode."""
    from vlash.core.rollforward import FunctionRollForward
    from vlash.runtime.clock import SimClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.workers import SimulatedDelayWorker

    if getattr(policy, "generator", None) is not None:
        policy.generator.manual_seed(seed + 1)
    offsets = meta.trained_offsets if mode == "vlash" and meta.max_offset > 0 else None
    engine = Engine(
        robot,
        SimulatedDelayWorker(policy, delay),
        EngineConfig(mode=mode, execution_horizon=k, trained_offsets=offsets),  # type: ignore[arg-type]
        SimClock(),
        None if estimator is None else FunctionRollForward(estimator),
        owns_worker=False,
        corrector=corrector,
    )
    return engine.run(max_steps, seed=seed)


def evaluate_point(
    make_env: Callable[[], Any],
    policy: Any,
    meta: Any,
    mode: str,
    delay: int,
    k: int,
    *,
    n: int,
    seed: int,
    max_steps: int,
    robot_kw: dict[str, Any],
    task: str,
    estimator: Callable[..., Any] | None = None,
    corrector: Any = None,
    method: str | None = None,
) -> dict[str, Any]:
    """Success of `n` seeded episodes at one (mode, Δ, K). estimator: a user roll-forward
    fn(state, pending, observation) -> state (`FunctionRollForward`); None: the action space's.
    corrector: an A2C2 head run on top of `mode`. method: the row's name (default `mode`)."""
    import gymnasium as gym

    from vlash.runtime.adapters import GymRobot

    envs = gym.vector.SyncVectorEnv([make_env for _ in range(n)])
    robot = GymRobot(envs, meta.action_space, **robot_kw)
    start = time.perf_counter()
    tl = run_point(
        robot,
        policy,
        meta,
        mode,
        delay,
        k,
        seed=seed,
        max_steps=max_steps,
        estimator=estimator,
        corrector=corrector,
    )
    wall = time.perf_counter() - start
    envs.close()
    if not robot.success_reported:
        raise ValueError(
            f"{task}: the env reported no info['is_success'] in {len(tl.ticks)} steps, so "
            "every success rate would read 0.00; pass --success module:fn (info dict -> bool "
            "or [num_envs] bools) that says when an episode succeeded"
        )
    p = float(robot.success().mean())
    m = tl.metrics()
    return {
        "task": task,
        "method": method or mode,
        "mode": mode,
        "delay": delay,
        "horizon": k,
        "success_rate": p,
        "ci95": _report.ci95(p, n),
        "n": n,
        "mean_return": float(robot.rewards.mean()),
        "metric": float(np.nanmean(robot.metric)) if np.isfinite(robot.metric).any() else None,
        "env_steps": n * len(tl.ticks),
        "policy_calls": len(tl.inferences),
        "rollforward_rel_error_max": m["rollforward_rel_error_max"],
        "rollforward_warning": m["rollforward_warning"],
        "corrector_ms_p50": m["corrector_ms_p50"],
        "wall_s": wall,
    }


def lerobot_grammar_help() -> str:
    """The help text of `vlash eval`'s other grammar: LeRobot's env registry (draccus)."""
    from lerobot.envs.configs import EnvConfig

    types = ", ".join(sorted(EnvConfig.get_known_choices()))
    return (
        "LeRobot's envs (the other grammar, draccus, as lerobot-eval): vlash eval "
        "--env.type=TYPE [--env.<field>=...] --policy.path=CKPT [--config YAML] [--modes ...] "
        f"[--delays ...] [--execution_horizon K]. TYPE: {types}. "
        "`vlash eval --env.type=TYPE --help` lists that grammar's options."
    )


def _respaced(policy: Any, meta: Any, changes: dict[str, Any]) -> tuple[Any, Any]:
    """The policy and its metadata under the overridden action space."""
    import dataclasses

    from vlash.policies.respaced import WithActionSpace, override

    space = override(meta.action_space, changes)
    return WithActionSpace(policy, space), dataclasses.replace(meta, action_space=space)


def checkpoint_names(specs: list[str]) -> dict[str, str]:
    """``DIR`` or ``NAME=DIR`` per checkpoint -> {name: dir}; names must be unique."""
    out: dict[str, str] = {}
    for spec in specs:
        label, sep, path = spec.partition("=")
        if not sep:
            label, path = Path(spec.rstrip("/")).name or spec, spec
        if label in out:
            raise ValueError(f"two checkpoints named {label!r}: name them, NAME=DIR")
        out[label] = path
    return out


@dataclass(frozen=True)
class GymEvalConfig:
    """`vlash eval --env=ID --policy=CKPT`: success vs inference delay on a gymnasium env."""

    env: str = ""  # gymnasium id, or module:factory (required)
    env_kwargs: str = "{}"  # JSON keyword arguments for the env
    imports: tuple[str, ...] = ()  # modules to import first (env registration); alias --import
    policy: tuple[str, ...] = option(
        (),
        help="vlash checkpoints (output, step or pretrained_model dirs), each as DIR or "
        "NAME=DIR (required); with several, every method runs on each, on the same env "
        "seeds, and its rows are labelled METHOD@NAME (NAME: the dir's name by default)",
    )
    action_space: str | None = option(
        None,
        help="JSON: replace fields of the checkpoint's action space for this run, e.g. "
        '\'{"scale": [0.01, 0.01, 0.01, 1.0], "hold": [null, null, null, -1.0]}\' '
        "(fields: kinds, state_source, scale, low, high, hold, gain)",
    )
    methods: tuple[str, ...] | None = option(
        None,
        help="alias --modes; default: sync naive vlash (+ the head's method with "
        "--corrector). Valid: " + _methods.describe(EVAL_METHODS),
    )
    delays: tuple[int, ...] = DELAYS  # inference delays Δ in control steps
    horizons: tuple[int, ...] = ()  # execution horizons K of the horizon panel
    horizon_delay: int = 1  # Δ of the horizon panel
    n: int = 20  # episodes per point (one vector env)
    max_steps: int | None = None  # default: the env's max_episode_steps, else 500
    state_key: str | None = None  # the observation key of the robot state
    env_state_key: tuple[str, ...] | None = None  # observation keys of the environment state
    task: str | None = None  # language instruction handed to the policy
    success: str | None = None  # module:fn, fn(info) -> success
    metric: str | None = option(
        None,
        help="module:fn, fn(info) -> float: a metric of yours, its mean at episodes' last step",
    )
    estimator: str | None = option(
        None, help="module:fn, a roll-forward fn(state, pending, observation) -> state"
    )
    corrector: str | None = option(
        None,
        help="an A2C2 head (vlash train a2c2) for --policy: the head of the A2C2 methods "
        "(given alone, it adds the one of its mode)",
    )
    out: str = "outputs/eval"  # where eval.{csv,json,png} go
    json: str | None = None  # also write the JSON here
    seed: int = 0  # env seed of every point (the same for every method)


PROG = "vlash eval"
ALIASES = {"import": "imports", "modes": "methods"}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if {"-h", "--help"} & set(argv):
        with contextlib.suppress(SystemExit):
            parse(GymEvalConfig, argv, prog=PROG, aliases=ALIASES)
        print("\n" + lerobot_grammar_help())  # LeRobot's import only for help
        raise SystemExit(0)
    cfg = parse(GymEvalConfig, argv, prog=PROG, aliases=ALIASES)
    if not cfg.env or not cfg.policy:
        raise usage_error(PROG, "--env and --policy are required")
    from vlash.policies import pretrained

    try:
        for name in cfg.methods or []:
            _methods.method(name, EVAL_METHODS)
        if cfg.n < 1 or any(d < 0 for d in cfg.delays):
            raise ValueError("--n must be >= 1 and delays >= 0")
        chosen = list(cfg.methods or ("sync", "naive", "vlash"))
        head = None
        if cfg.corrector:
            from vlash.policies import a2c2

            head = a2c2.load(cfg.corrector)
            own = [n for n in EVAL_METHODS if _methods.METHODS[n].corrector]
            mine = [n for n in own if _methods.METHODS[n].mode == head.meta.mode]
            if not mine:
                raise ValueError(
                    f"{cfg.corrector} is a head for mode {head.meta.mode}; no A2C2 method "
                    f"runs that mode (methods with a head: {own})"
                )
            if not any(_methods.METHODS[n].corrector for n in chosen):
                chosen.append(mine[0])
        for name in chosen:
            m = _methods.METHODS[name]
            if m.corrector and head is None:
                raise ValueError(f"method {name} needs an A2C2 head: --corrector DIR")
            if m.corrector and head is not None and m.mode != head.meta.mode:
                raise ValueError(
                    f"method {name} runs mode {m.mode}; {cfg.corrector} was trained for "
                    f"{head.meta.mode}"
                )
        make_env = env_factory(cfg.env, json.loads(cfg.env_kwargs), list(cfg.imports))
        named = checkpoint_names(list(cfg.policy))
        if len(named) > 1 and head is not None:
            raise ValueError("--corrector goes with one --policy (a head is trained on one base)")
        loaded = {label: pretrained.load(path) for label, path in named.items()}
        if cfg.action_space:
            changes = json.loads(cfg.action_space)
            if not isinstance(changes, dict):
                raise ValueError("--action_space must be a JSON object of ActionSpace fields")
            loaded = {
                label: _respaced(policy, ckpt_meta, changes)
                for label, (policy, ckpt_meta) in loaded.items()
            }
        modes = {_methods.METHODS[n].mode for n in chosen}
        for label, (policy, _) in loaded.items():
            if modes & {"rtc"} and not policy.supports_rtc:
                raise ValueError(f"{named[label]} does not support rtc (guided sampling)")
        horizons = {m.horizon for _, m in loaded.values()}
        if len(horizons) > 1:
            raise ValueError(f"the checkpoints have different chunk sizes {sorted(horizons)}")
        meta = next(iter(loaded.values()))[1]
        grid = points(chosen, list(cfg.delays), list(cfg.horizons), cfg.horizon_delay, meta.horizon)
        success_fn = resolve_callable(cfg.success) if cfg.success else None
        metric_fn = resolve_callable(cfg.metric) if cfg.metric else None
        estimator = resolve_callable(cfg.estimator) if cfg.estimator else None
        probe = make_env()
        spec = getattr(probe, "spec", None)
        max_steps = cfg.max_steps or getattr(spec, "max_episode_steps", None) or 500
        probe.close()
    except (ValueError, FileNotFoundError, ImportError) as e:
        raise usage_error(PROG, str(e)) from None
    robot_kw: dict[str, Any] = {
        "state_key": cfg.state_key,
        "env_state_key": list(cfg.env_state_key) if cfg.env_state_key else None,
        "task": cfg.task,
        "success_fn": success_fn,
        "metric_fn": metric_fn,
    }
    name = cfg.env
    start = time.perf_counter()
    results = []
    several = len(loaded) > 1
    methods = [
        f"{m}@{label}" if several else m
        for label in loaded
        for m in dict.fromkeys(m for m, _, _ in grid)
    ]
    for (label, (policy, ckpt_meta)), (method, d, k) in itertools.product(loaded.items(), grid):
        m = _methods.METHODS[method]
        mode = m.mode
        shown = f"{method}@{label}" if several else method
        r = evaluate_point(
            make_env,
            policy,
            ckpt_meta,
            mode,
            d,
            k,
            n=cfg.n,
            seed=cfg.seed,
            max_steps=max_steps,
            robot_kw=robot_kw,
            task=name,
            estimator=estimator,
            corrector=head if m.corrector else None,
            method=shown,
        )
        r["checkpoint"] = label
        results.append(r)
        print(
            f"{shown:6s} Δ={d} K={k}: success {r['success_rate']:.2f} ± {r['ci95']:.2f}, "
            f"return {r['mean_return']:.3g}"
            + ("" if r["metric"] is None else f", metric {r['metric']:.4g}")
            + (f"  [{r['rollforward_warning']}]" if r["rollforward_warning"] else "")
        )
    wall = time.perf_counter() - start
    everything = results + _report.task_means(results)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = [
        "task",
        "method",
        "delay",
        "horizon",
        "success_rate",
        "ci95",
        "n",
        "mean_return",
        "metric",
        "rollforward_rel_error_max",
    ]
    with open(out / "eval.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(everything)
    panels: dict[str, Any] = dict(
        delays=list(cfg.delays), horizon_delay=cfg.horizon_delay, max_horizon=meta.horizon
    )
    png = _report.plot(
        everything,
        out / "eval.png",
        [name],
        methods,
        title=f"vlash eval {name}: H={meta.horizon}, {cfg.n} episodes per point, 95% CI bands",
        sync=(),  # sync ran at every Δ: each row shows its own
        **panels,
    )
    env_steps = sum(r["env_steps"] for r in results)
    payload = {
        "config": {
            **dataclasses.asdict(cfg),
            "methods": chosen,
            "max_steps": max_steps,
            "H": meta.horizon,
        },
        "checkpoint": meta.to_dict(),
        "checkpoints": {
            label: {"path": named[label], **m.to_dict()} for label, (_, m) in loaded.items()
        },
        "machine": machine(),
        "throughput": {
            "wall_s": wall,
            "env_steps": env_steps,
            "env_steps_per_s": env_steps / max(wall, 1e-9),
        },
        "results": everything,
    }
    write_json(out / "eval.json", payload)
    if cfg.json:
        write_json(cfg.json, payload)
    for panel, text in _report.panel_tables(everything, methods, task=name, sync=(), **panels):
        print(f"\n{name}, panel {panel}, n={cfg.n}:")
        print(text)
    print(f"\n{env_steps / max(wall, 1e-9):.0f} env steps/s, wall {wall:.1f} s")
    print(f"wrote {out / 'eval.csv'}, {out / 'eval.json'}, {png}")
    return 0
