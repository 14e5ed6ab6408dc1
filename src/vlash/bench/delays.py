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
    rtc               engine rtc: exact RTC (PI's soft prefix weights, β = 5, VJP through
                      the denoiser), plain checkpoint; variant rtc_soft
    rtc_hard          the same with the hard mask (1 on the frozen prefix, 0 after)
    bid               engine rtc timing, the policy's BID selection (16 samples, backward
                      loss sum_i W_i ||a_i - prev_i||_2, soft W), plain checkpoint
    vlash             engine vlash: robot state rolled forward over the Δ pending actions
                      by the action space's rules (variant vlash_analytic), world part as
                      observed, checkpoint trained with offsets (Δmax = 4)
    vlash_no_offsets  engine vlash with the plain checkpoint (the ablation)
    vlash_simulator   vlash, the state estimated by stepping a copy of the task through
                      the pending actions with its own action noise (the paper's Kinetix
                      variant, `vlash.sim.rollforward`)
    rtc_train         engine rtc_train: RTC's timing, the Δ pending actions fed as a clean
                      prefix (training-time RTC), checkpoint rtc_train
    vlash_rtc_train   engine vlash_rtc_train: rtc_train plus the state rolled forward over
                      those actions, checkpoint offsets_rtc_train
    vlash_simulator_no_offsets, vlash_rtc_train_simulator
                      the ablation and the combination with the simulator roll-forward

Axes (issue 12): `--suites` (kinematic | dynamics arm), `--action_kinds` (delta |
absolute), `--observations` (symbolic | image), each combination with its own checkpoints
(`vlash.bench.delays_train.checkpoint_dir`), `--action_noise` in evaluation (as in the
demos; per suite with SUITE=X, e.g. dynamics=0.1). `--rtc_s_sweep` adds PI's sweep: naive and the RTC methods at every execution
horizon s in [max(Δ,1), H-Δ] (RTC's s is the K executed per chunk). `--all`: every method,
axis and the s sweep. Every row carries suite, action_kind, observation, variant
(`Method.label`), checkpoint, s (naive/RTC) and the boundary jump / jerk of its rollouts.

Checkpoints come from `python -m vlash.bench.delays_train` (see there). Writes
`<out>/delays.{csv,json,png}` (and one png per extra axis combination); `--json FILE` also
writes the JSON there. Points run in `--jobs` processes (1 torch thread each) and are
appended to `<out>/delays.partial.jsonl` as they finish; `--resume` reuses them (a long
sweep can be continued). Every point uses the same seeds, so all methods face the same
initial states and disturbances.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlash.bench.delays_train import (
    ACTION_KINDS,
    DISTURBANCE,
    OBSERVATIONS,
    SUITES,
    ActionKind,
    ObservationKind,
    Suite,
)
from vlash.cli_args import option, parse, usage_error
from vlash.report import machine, write_json
from vlash.runtime import lifetime as _lifetime
from vlash.runtime import methods as _methods
from vlash.runtime.methods import Method
from vlash.runtime.modes import ModeName
from vlash.sim import sweep_report as _report
from vlash.sim import tasks as _tasks
from vlash.sim.latency import LATENCY_MODELS, LatencyModel
from vlash.sim.sweep_report import ci95, task_means

__all__ = ["Setting", "ci95", "grid", "lookup", "main", "plot", "summary", "task_means"]

HORIZON = 8
DELAYS = (0, 1, 2, 3, 4)
HORIZONS = (1, 2, 3, 4, 5, 6, 7)
HORIZON_PANEL_DELAY = 1


SWEEP_METHODS: tuple[str, ...] = tuple(
    n for n, m in _methods.METHODS.items() if m.estimator != "lag"
)
"""Every method of the registry (`vlash.runtime.methods`) this sweep can run (the servo-lag
roll-forward belongs to the manipulation suite)."""
METHODS: dict[str, Method] = {n: _methods.METHODS[n] for n in SWEEP_METHODS}

DEFAULT_METHODS = ("sync", "naive", "rtc", "rtc_hard", "bid", "vlash", "vlash_no_offsets")
"""What a plain run sweeps (the shipped checkpoints cover them); `--all` runs every METHODS
entry."""
CORRECTOR_METHODS = tuple(n for n, m in METHODS.items() if m.corrector)


def method(name: str) -> Method:
    return _methods.method(name, SWEEP_METHODS)


@dataclass(frozen=True)
class Setting:
    """One combination of the sweep's axes. suite, action kind and observation each have
    their own checkpoints; the latency model (`vlash.sim.latency`) is how long each
    inference takes around the point's Δ (the same checkpoints)."""

    suite: Suite = "kinematic"
    action_kind: ActionKind = "delta"
    observation: ObservationKind = "symbolic"
    latency_model: LatencyModel = "fixed"

    def __post_init__(self) -> None:
        for name, value, valid in (
            ("suite", self.suite, SUITES),
            ("action kind", self.action_kind, ACTION_KINDS),
            ("observation", self.observation, OBSERVATIONS),
            ("latency model", self.latency_model, LATENCY_MODELS),
        ):
            if value not in valid:
                raise ValueError(f"unknown {name} {value!r}; valid: {list(valid)}")

    @property
    def tag(self) -> str:
        tag = f"{self.suite}-{self.action_kind}-{self.observation}"
        return tag if self.latency_model == "fixed" else f"{tag}-{self.latency_model}"

    def row(self) -> dict[str, str]:
        return {
            "suite": self.suite,
            "action_kind": self.action_kind,
            "observation": self.observation,
            "latency_model": self.latency_model,
        }


S_SWEEP_MODES: tuple[ModeName, ...] = ("naive", "rtc", "rtc_train")
"""Engine modes whose execution horizon is RTC's s (chunks executed from index Δ)."""


def s_sweep(delays: list[int], horizon: int = HORIZON) -> list[tuple[int, int]]:
    """PI's evaluation grid: every (Δ, s) with s in [max(Δ,1), H-Δ]."""
    return [(d, s) for d in delays for s in range(max(d, 1), horizon - d + 1)]


def grid(
    methods: list[str],
    delays: list[int],
    horizons: list[int],
    horizon_delay: int,
    rtc_s_sweep: bool = False,
    horizon: int = HORIZON,
) -> list[tuple[str, int, int]]:
    """Unique (method, Δ, K) points of both panels at chunk size `horizon`. Sync always runs
    at Δ = 0 with the panel's K. `rtc_s_sweep`: naive and the rtc-mode methods also run
    `s_sweep(delays)`. Raises if a point cannot run, listing the valid K."""
    points: list[tuple[str, int, int]] = []
    wanted = [(d, max(d, 1)) for d in delays] + [(horizon_delay, k) for k in horizons]
    for name in methods:
        m = method(name)
        extra = s_sweep(delays, horizon) if rtc_s_sweep and m.mode in S_SWEEP_MODES else []
        for d, k in wanted + extra:
            d = 0 if m.mode == "sync" else d
            kmax = m.max_execution_horizon(d, horizon)
            if not 1 <= k <= kmax:
                raise ValueError(
                    f"method {name} cannot run K={k} at Δ={d} with H={horizon}: "
                    f"valid K: 1..{kmax} (K <= H - Δ for naive/rtc/bid, K <= H otherwise)"
                )
            if (name, d, k) not in points:
                points.append((name, d, k))
    return points


IMAGE_VARIANTS = ("plain", "offsets")
"""The checkpoint variants `vlash.bench.image_train` trains for image observations."""
SHIPPED_CHECKPOINTS = Path(__file__).resolve().parent.parent / "assets" / "delays"
"""The ten checkpoints of the default suite (disturbance 0.25), shipped as package data so
the sweep runs on a fresh install; `python -m vlash.bench.delays_train` reproduces them."""


class PolicyCache:
    """Loads each (setting, task, variant, RTC settings) checkpoint once; refuses one whose
    demos were recorded at another disturbance, suite, action noise or observation than
    the sweep runs at.

    checkpoints: a directory laid out as `vlash.bench.delays_train.checkpoint_dir`; None:
    the training cache (`vlash.bench.delays_train.DEFAULT_OUT`) where it has the
    checkpoint, else the shipped one (`SHIPPED_CHECKPOINTS`, kinematic / delta / symbolic
    only)."""

    def __init__(
        self,
        checkpoints: str | Path | None,
        disturbance: float | None = None,
        action_noise: float | Mapping[str, float] = 0.0,
    ):
        from vlash.bench.delays_train import DEFAULT_OUT, DISTURBANCE

        self.roots = (
            [Path(checkpoints)] if checkpoints else [Path(DEFAULT_OUT), SHIPPED_CHECKPOINTS]
        )
        self.disturbance = DISTURBANCE if disturbance is None else float(disturbance)
        self.action_noise: dict[str, float] = (
            {s: float(action_noise) for s in SUITES}
            if isinstance(action_noise, int | float)
            else {s: float(action_noise.get(s, 0.0)) for s in SUITES}
        )
        """suite -> the env's action noise in evaluation (= the checkpoints' demos)."""
        self._cache: dict[tuple, Any] = {}
        self.paths: dict[tuple[str, str, Setting], Path] = {}
        """(task, variant, setting) -> the directory it was loaded from."""

    def train_command(
        self,
        task: str | list[str],
        variant: str | list[str],
        setting: Setting,
        correctors: list[str] = (),  # type: ignore[assignment]
    ) -> str:
        """The call that makes the missing checkpoint(s): `vlash.bench.delays_train`
        (symbolic observations) or `vlash.bench.image_train` (image observations); both
        reuse the checkpoints they already have."""
        trainer = "image_train" if setting.observation == "image" else "delays_train"
        tasks = task if isinstance(task, str) else " ".join(task)
        variants = variant if isinstance(variant, str) else " ".join(variant)
        cmd = (
            f"python -m vlash.bench.{trainer} --tasks {tasks} --variants {variants} "
            f"--out {self.roots[0]} --disturbance {self.disturbance}"
        )
        if setting.suite != "kinematic":
            cmd += f" --suite {setting.suite}"
        if setting.action_kind != "delta":
            cmd += f" --action_kind {setting.action_kind}"
        if self.action_noise[setting.suite]:
            cmd += f" --action_noise {self.action_noise[setting.suite]}"
        if correctors:
            cmd += " --correctors " + " ".join(correctors)
        return cmd

    def checkpoint_id(self, task: str, variant: str, setting: Setting = Setting()) -> str:
        """The checkpoint's directory relative to its root: `[<root name>/]<suite>/<name>`,
        with the root's name when the root is a training seed's (no machine paths)."""
        path = self.find(task, variant, setting)
        root = next(r for r in self.roots if path.is_relative_to(r))
        rel = path.relative_to(root).as_posix()
        return rel if root == SHIPPED_CHECKPOINTS else f"{root.name}/{rel}"

    def find(self, task: str, variant: str, setting: Setting = Setting()) -> Path:
        """The checkpoint directory of (task, variant, setting); FileNotFoundError naming
        the command that trains it."""
        from vlash.bench.delays_train import checkpoint_dir
        from vlash.policies import pretrained

        candidates = [
            checkpoint_dir(
                r,
                task,
                variant,
                setting.action_kind,
                suite=setting.suite,
                observation=setting.observation,
            )
            for r in self.roots
        ]
        path = next((c for c in candidates if pretrained.is_checkpoint(c)), None)
        if path is None:
            raise FileNotFoundError(
                f"no checkpoint {' or '.join(map(str, candidates))}; train it with: "
                + self.train_command(task, variant, setting)
            )
        return path

    def find_corrector(self, task: str, m: Method, setting: Setting = Setting()) -> Path:
        """The A2C2 head of method `m` on its base checkpoint; FileNotFoundError naming the
        command that trains it."""
        from vlash.bench.delays_train import corrector_dir
        from vlash.policies import a2c2

        path = corrector_dir(self.find(task, m.variant, setting), m.mode)
        if not a2c2.is_corrector(path):
            name = next(n for n, x in METHODS.items() if x == m)
            raise FileNotFoundError(
                f"no A2C2 head {path}; train it with: "
                + self.train_command(task, m.variant, setting, [name])
            )
        return path

    def corrector(self, task: str, m: Method, setting: Setting = Setting()) -> Any:
        """The loaded A2C2 head of `m` (None for a method without one), cached."""
        if not m.corrector:
            return None
        from vlash.policies import a2c2

        key = ("a2c2", setting, task, m.variant, m.mode)
        if key not in self._cache:
            self._cache[key] = a2c2.load(self.find_corrector(task, m, setting))
        return self._cache[key]

    def unsupported(self, task: str, m: Method, setting: Setting = Setting()) -> str | None:
        """Why the checkpoint's policy type cannot run `m` (e.g. BID or the hard mask on
        the small VLA, which has guided soft-mask RTC only); None when it can."""
        from vlash.policies import pretrained

        needs = [
            k
            for k, v in (
                ("rtc_method", m.rtc_method != "guided"),
                ("rtc_mask", m.rtc_mask != "soft"),
            )
            if v
        ]
        if not needs:
            return None
        ptype = pretrained.read_meta(self.find(task, m.variant, setting)).policy_type
        allowed = pretrained.REGISTRY[ptype][1] if ptype in pretrained.REGISTRY else ()
        missing = [k for k in needs if k not in allowed]
        return f"a {ptype} policy has no {', '.join(missing)} setting" if missing else None

    def get(self, task: str, m: Method, setting: Setting = Setting()):
        from vlash.bench.delays_train import checkpoint_demos
        from vlash.policies import pretrained

        key = (setting, task, m.variant, m.rtc_method, m.rtc_mask)
        if key not in self._cache:
            path = self.find(task, m.variant, setting)
            self.paths[(task, m.variant, setting)] = path
            # only the non-default RTC settings: a policy type without them refuses clearly
            overrides: dict[str, Any] = {}
            if m.rtc_method != "guided":
                overrides["rtc_method"] = m.rtc_method
            if m.rtc_mask != "soft":
                overrides["rtc_mask"] = m.rtc_mask
            policy, meta = pretrained.load(
                path, task=task, action_kind=setting.action_kind, **overrides
            )
            demos = checkpoint_demos(meta)
            want = {
                "disturbance": self.disturbance,
                "suite": setting.suite,
                "action_noise": self.action_noise[setting.suite],
                "observation": setting.observation,
            }
            if demos["disturbance"] != self.disturbance:
                raise ValueError(
                    f"{path} was trained on demos at disturbance {demos['disturbance']} but "
                    f"the sweep runs at {self.disturbance}: pass --disturbance "
                    f"{demos['disturbance']}, or train a matching cache with: python -m "
                    f"vlash.bench.delays_train --disturbance {self.disturbance} --out DIR"
                )
            bad = {k: (demos[k], v) for k, v in want.items() if demos[k] != v}
            if bad:
                got = ", ".join(f"{k} {a!r} (sweep: {b!r})" for k, (a, b) in bad.items())
                raise ValueError(
                    f"{path} was trained on demos with {got}; train a matching cache with: "
                    + self.train_command(task, m.variant, setting).replace(
                        f"--out {self.roots[0]}", "--out DIR"
                    )
                )
            self._cache[key] = (policy, meta)
        return self._cache[key]


def _reseed(policy: Any, seed: int) -> None:
    """Seed the policy's sampling noise (flow mixer: `generator`; small VLA: `_gen`)."""
    gen = getattr(policy, "generator", None) or getattr(policy, "_gen", None)
    if gen is not None:
        gen.manual_seed(seed)


def _estimator(m: Method, task: Any, seed: int, space: Any = None) -> Any:
    """The roll-forward of a vlash method: None (the engine's analytic default), the policy's
    `space` with the units `calibrate` fits from the task's expert demos (`fitted_space`), or
    a copy of `task` stepped through the pending actions with its own action noise (same
    level as the task's, `--action_noise`, from another seed)."""
    if m.estimator == "analytic":
        return None
    if m.estimator == "fitted":
        from vlash.core.rollforward import ActionRollForward

        return ActionRollForward(
            fitted_space(task.name, task.suite, task.action_kind, task.action_noise, space)
        )
    from vlash.sim.rollforward import SimulatorRollForward

    return SimulatorRollForward(task, seed=seed + 7919)


FIT_EPISODES = 64
"""Expert demos the fitted roll-forward is calibrated on (seed FIT_SEED, none of the
evaluated episodes' seeds)."""
FIT_SEED = 104_729


@functools.cache
def _fitted_units(
    task_name: str, suite: str, kind: str, noise: float
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    from vlash.sim import demos

    cal = demos.expert_calibration(
        task_name,
        FIT_EPISODES,
        kind,  # type: ignore[arg-type]
        FIT_SEED,
        DISTURBANCE,
        suite=suite,  # type: ignore[arg-type]
        action_noise=noise,
    )
    return cal.scale, cal.gain


def fitted_space(task_name: str, suite: str, kind: str, noise: float, space: Any) -> Any:
    """`space` (the policy's) with the delta scales and absolute gains `vlash.core.calibrate`
    fits from FIT_EPISODES expert demos of the task at its suite's action noise."""
    scale, gain = _fitted_units(task_name, suite, kind, float(noise))
    return space.with_units(scale=scale, gain=gain)


def _task_config(task_name: str, setting: Setting, policy: Any) -> Any:
    """None (the task's own config) for symbolic observations; for image ones the rendered
    frames at the policy's image size with the motion trail (`vlash.sim.image_obs`)."""
    if setting.observation == "symbolic":
        return None
    from vlash.sim import image_obs as _image_obs

    model_cfg = getattr(getattr(policy, "model", None), "config", None)
    size = getattr(model_cfg, "image_size", _image_obs.IMAGE_SIZE)
    return _image_obs.task_config(task_name, image_size=size)


def _ms(seconds: list[float], q: float) -> float | None:
    return float(np.percentile(seconds, q) * 1e3) if seconds else None


def _finite(v: float) -> float | None:
    return None if math.isnan(v) else v


def joint_jerk_rms(tl: Any, dims: int = 2) -> float:
    """RMS third time-derivative of the joint positions (the first `dims` state dims: the
    kinematic state is q, the dynamics one [q, qd]), over every env and tick of the run."""
    if len(tl.states) < 4:
        return float("nan")
    q = tl.state_array()[..., :dims]
    return float(np.sqrt(np.mean((np.diff(q, n=3, axis=0) / tl.period_s**3) ** 2)))


def evaluate_point(
    task_name: str,
    name: str,
    delay: int,
    k: int,
    n: int,
    policies: PolicyCache,
    seed: int = 0,
    setting: Setting = Setting(),
) -> dict[str, Any]:
    """One point: success of `name` on `n` rollouts of `task_name` in `setting` (seeded:
    every method faces the same initial states and disturbances), with the rollouts'
    boundary jump (mean |a_u - a_prev| at chunk switches; None without a switch) and jerk
    (`joint_jerk_rms`). `setting.latency_model` (`vlash.sim.latency`): fixed Δ, or each
    inference's delay drawn around Δ (the same draws for every method; the engine measures
    them). Sync runs at Δ = 0 in every latency model (the upper bound)."""
    from vlash.sim import latency as _latency
    from vlash.sim import tasks as _tasks
    from vlash.sim.evaluate import run_engine

    m = method(name)
    policy, meta = policies.get(task_name, m, setting)
    _reseed(policy, seed + 1)
    task = _tasks.make_task(
        task_name,
        n,
        action_kind=setting.action_kind,
        seed=seed,
        disturbance=policies.disturbance,
        suite=setting.suite,
        action_noise=policies.action_noise[setting.suite],
        config=_task_config(task_name, setting, policy),
    )
    offsets = meta.trained_offsets if m.rolls_forward and m.variant != "plain" else None
    estimator = _estimator(m, task, seed, policy.action_space)
    extra: dict[str, Any] = {} if estimator is None else {"estimator": estimator}
    corrector = policies.corrector(task_name, m, setting)
    if corrector is not None:
        extra["corrector"] = corrector
    lm = setting.latency_model if m.mode != "sync" else "fixed"
    draws = _latency.sampler(lm, delay, seed, int(meta.horizon))
    if draws is not None:
        extra["delay_sampler"] = draws
    start, cpu = time.perf_counter(), time.process_time()
    success, tl = run_engine(
        task,
        policy,
        mode=m.mode,
        delay=delay,
        execution_horizon=k,
        seed=seed,
        trained_offsets=offsets,
        **extra,
    )
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    p = float(success.mean())
    jump, within = (_finite(v) for v in tl.boundary_discontinuity())
    training = meta.training
    head = None if corrector is None else corrector.meta.training
    tl_delays = [r.end_tick - r.start_tick for r in tl.inferences if r.end_tick is not None]
    return {
        "task": task_name,
        "method": name,
        **setting.row(),
        "variant": m.label,
        "checkpoint": m.variant,
        "delay": delay,
        "horizon": k,
        "s": k if m.mode in S_SWEEP_MODES else None,
        "chunk": int(policy.horizon),
        "delay_mean": float(np.mean(tl_delays)) if tl_delays else None,
        "delay_max": max(tl_delays) if tl_delays else None,
        "env_seed": seed,
        "policy_seed": seed + 1,
        "training_seed": None if training is None else training.seed,
        "train_steps": None if training is None else training.steps,
        "train_wall_s": None if training is None else training.wall_s,
        "d_max": trained_d_max(meta),
        "corrector_steps": None if head is None else head["steps"],
        "corrector_train_wall_s": None if head is None else head["wall_s"],
        "checkpoint_id": policies.checkpoint_id(task_name, m.variant, setting),
        "corrector_ms_p50": _ms(tl.corrector_s, 50),
        "corrector_ms_p99": _ms(tl.corrector_s, 99),
        "success_rate": p,
        "ci95": ci95(p, n),
        "n": n,
        "disturbance": policies.disturbance,
        "action_noise": policies.action_noise[setting.suite],
        "boundary_jump": jump,
        "within_chunk_step": within,
        "jerk_rms": _finite(joint_jerk_rms(tl, task.action_space.action_dim)),
        "env_steps": n * len(tl.ticks),
        "policy_calls": len(tl.inferences),
        "wall_s": wall,
        "cpu_s": cpu,
    }


def trained_d_max(meta: Any) -> int:
    """The largest delay a checkpoint was trained for: its offsets' bound (VLASH) or its
    training-time RTC prefix bound, 0 for a plain checkpoint."""
    offsets = max(meta.trained_offsets) if meta.trained_offsets else 0
    rtc = meta.rtc_train.max_delay if meta.rtc_train is not None else 0
    return int(max(offsets, rtc))


_WORKER_POLICIES: list[PolicyCache] = []


def policy_caches(
    checkpoints: list[str] | None,
    disturbance: float | None = None,
    action_noise: float | Mapping[str, float] = 0.0,
) -> list[PolicyCache]:
    """One cache per checkpoint set (a training seed's root); none given: the default one."""
    roots: list[str | None] = list(checkpoints) if checkpoints else [None]
    return [PolicyCache(r, disturbance, action_noise) for r in roots]


def _init_worker(
    checkpoints: list[str] | None,
    disturbance: float,
    action_noise: float | Mapping[str, float] = 0.0,
    parent: int | None = None,
) -> None:
    """Per process: one torch thread, one policy cache per checkpoint set; the worker ends
    itself when the sweep's process is gone (a SIGTERM or kill -9 of the parent leaves no
    orphan burning CPU)."""
    import torch

    global _WORKER_POLICIES
    if parent is not None:
        _lifetime.die_with_parent(parent)
    torch.set_num_threads(1)
    _WORKER_POLICIES = policy_caches(checkpoints, disturbance, action_noise)


Item = tuple[Setting, str, str, int, int, int]
"""(setting, task, method, Δ, K, checkpoint set): one point of the sweep with one set."""


def _point(item: Item, n: int, seed: int) -> dict[str, Any]:
    setting, task, name, d, k, i = item
    row = evaluate_point(task, name, d, k, n, _WORKER_POLICIES[i], seed, setting)
    return {**row, "checkpoint_set": i}


def lookup(
    results: list[dict],
    task: str,
    name: str,
    delay: int,
    k: int,
    setting: Setting | None = None,
) -> dict | None:
    """The row of (task, method, Δ, K), in `setting` (None: any)."""
    return _report.lookup(
        results,
        task,
        name,
        delay,
        k,
        sync=METHODS[name].mode == "sync",
        where=None if setting is None else setting.row(),
    )


def _sync(methods: list[str]) -> list[str]:
    return [m for m in methods if METHODS[m].mode == "sync"]


def plot(
    results: list[dict],
    path: Path,
    tasks: list[str],
    methods: list[str],
    cfg: DelaysBenchConfig,
    chunk: int,
    setting: Setting | None = None,
) -> Path:
    where = None if setting is None else setting.row()
    axes = "" if setting is None else f"{setting.tag}, "
    return _report.plot(
        results,
        path,
        tasks,
        methods,
        delays=list(cfg.delays),
        horizon_delay=cfg.horizon_delay,
        max_horizon=chunk,
        title=f"vlash bench delays: {axes}H={chunk}, {cfg.n} rollouts per point, 95% CI bands",
        sync=_sync(methods),
        where=where,
    )


def summary(
    results: list[dict], cfg: DelaysBenchConfig, setting: Setting | None = None
) -> dict[str, Any]:
    """The issue's targets, averaged over tasks (in `setting`; None: any)."""

    def get(name, d):
        if name not in METHODS:
            return None
        r = lookup(results, "mean", name, d, max(d, 1), setting)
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


def _pooled_ms(rows: list[dict], key: str) -> float | None:
    """The median of a per-point corrector timing over the points that ran a head (batched
    over the point's envs: the JSON's top-level corrector_ms_p50/p99 is batch 1, `a2c2.time_per_tick`)."""
    vals = [r[key] for r in rows if r.get(key) is not None]
    return float(np.median(vals)) if vals else None


STUDY_METHODS = (
    "sync",
    "naive",
    "rtc",
    "rtc_train",
    "vlash",
    "vlash_simulator",
    "vlash_no_offsets",
    "a2c2",
    "vlash_a2c2",
    "rtc_train_a2c2",
)
"""The methods of the equal-terms comparison: the paper's baselines, training-time RTC, VLASH
(analytic and the paper's simulator roll-forward: on the dynamics suite the sum of pending
delta commands is not where a servo with inertia ends up) and its ablation, A2C2 and the two
combinations with a correction head."""
STUDY_ROOT = SHIPPED_CHECKPOINTS.parent / "methods"
STUDY: dict[str, Any] = {
    "tasks": ["balance", "goalie"],
    "seeds": [0, 1, 2],
    "latency_models": ["fixed", "lognormal", "spike"],
    "n": 256,
    "quick_n": 16,
    "steps": 2000,
    "chunks": {
        # absolute targets (the paper's SO-101 setting) at H = 8, fixed latency; --quick
        # covers both action kinds
        8: {
            "max_offset": 4,
            "delays": [0, 1, 2, 3, 4],
            "quick_action_kinds": ["delta", "absolute"],
        },
        # variable latency is measured at H = 8; the longer chunks at a fixed Δ (CPU time)
        16: {"max_offset": 8, "delays": [0, 2, 4, 6, 8], "latency_models": ["fixed"]},
        # the comparison study's high-delay regime (its d up to 15 / 20): Δ up to 12
        32: {"max_offset": 12, "delays": [0, 2, 4, 6, 8, 10, 12], "latency_models": ["fixed"]},
    },
}
"""The comparison's protocol: the dynamics suite (inertia, acceleration limit, state [q, q̇]),
delta actions, PI's action noise 0.1, every variant trained for the same steps on its seed's
demos, per chunk size H with its d_max (`python -m vlash.bench.delays_train --suite dynamics
--action_noise 0.1 --steps 2000 --horizon H --max_offset D --seed S --variants plain offsets
rtc_train --correctors a2c2 vlash_a2c2 rtc_train_a2c2`), shipped in `study_root(H, S)`; Δ up to
d_max (naive timing executes K = Δ actions from index Δ: 2Δ <= H)."""


IMAGE_STUDY: dict[str, Any] = {
    "chunk": 8,
    "tasks": ["whack_a_mole"],
    "suite": "kinematic",
    "methods": ["sync", "naive", "rtc", "vlash", "vlash_no_offsets"],
    "steps": 4000,
}
"""The study's image part (`--study --observations=image`): the small VLA on rendered frames
(`vlash.bench.image_train`, plain and offsets, 4,000 steps each, training seeds 0-2,
shipped beside the H = 8 checkpoints in `study_root(8, S)/kinematic-image`), the kinematic
suite, delta actions, the methods that run on those two variants; whack_a_mole only (the
task where the image policy is good at Δ = 0; a CPU budget)."""


def study_root(chunk: int, seed: int) -> Path:
    """Where the study's checkpoints of chunk size `chunk` and training seed `seed` ship."""
    return STUDY_ROOT / f"h{chunk}" / f"seed{seed}"


def study_defaults(cfg: DelaysBenchConfig) -> DelaysBenchConfig:
    """`cfg` with what `--study H` sets filled where the command line left it unset: the
    symbolic study, or with `--observations=image` its image part (`IMAGE_STUDY`)
    (ValueError for an H with no study, or images mixed with symbolic)."""
    if cfg.study is None or cfg.study not in STUDY["chunks"]:
        raise ValueError(f"--study: no study at H={cfg.study}; valid: {list(STUDY['chunks'])}")
    chunk = STUDY["chunks"][cfg.study]
    part: dict[str, Any]
    if cfg.observations is not None and "image" in cfg.observations:
        if cfg.observations != ("image",) or cfg.study != IMAGE_STUDY["chunk"]:
            raise ValueError(
                f"--study --observations=image: the image study is its own sweep at H = "
                f"{IMAGE_STUDY['chunk']} (--observations=image alone, not with symbolic)"
            )
        part = {
            "tasks": IMAGE_STUDY["tasks"],
            "methods": IMAGE_STUDY["methods"],
            "suites": [IMAGE_STUDY["suite"]],
            "action_kinds": ["delta"],
            "action_noise": ["0"],
            "latency_models": ["fixed"],
        }
    else:
        part = {
            "tasks": STUDY["tasks"],
            "methods": STUDY_METHODS,
            "suites": ["dynamics"],
            "action_kinds": chunk.get("quick_action_kinds", ["delta"]) if cfg.quick else ["delta"],
            "action_noise": ["dynamics=0.1"],
            "latency_models": chunk.get("latency_models", STUDY["latency_models"]),
        }
    delays = cfg.delays
    if delays == DELAYS:
        delays = tuple(chunk["delays"][::2] if cfg.quick else chunk["delays"])
    filled: dict[str, Any] = {k: getattr(cfg, k) or tuple(v) for k, v in part.items()}
    return dataclasses.replace(
        cfg,
        checkpoints=cfg.checkpoints or tuple(str(study_root(cfg.study, s)) for s in STUDY["seeds"]),
        n=cfg.n or (STUDY["quick_n"] if cfg.quick else STUDY["n"]),
        horizons=() if cfg.horizons is None else cfg.horizons,
        delays=delays,
        **filled,
    )


def resolve(cfg: DelaysBenchConfig) -> DelaysBenchConfig:
    """`cfg` with every default that depends on other options filled (`--study`, `--quick`,
    `--all`), so the sweep reads one complete config."""
    from vlash.sim import tasks as _tasks

    if cfg.study is not None:
        cfg = study_defaults(cfg)
    return dataclasses.replace(
        cfg,
        action_noise=cfg.action_noise or ("0",),
        latency_models=cfg.latency_models or ("fixed",),
        n=cfg.n or (64 if cfg.quick else 1024),
        horizons=cfg.horizons
        if cfg.horizons is not None
        else ((2, 4, 7) if cfg.quick else HORIZONS),
        tasks=cfg.tasks or tuple(sorted(_tasks.TASKS)),
        methods=cfg.methods or tuple(METHODS if cfg.all else DEFAULT_METHODS),
        suites=cfg.suites or (tuple(SUITES) if cfg.all else ("kinematic",)),
        action_kinds=cfg.action_kinds or (tuple(ACTION_KINDS) if cfg.all else ("delta",)),
        observations=cfg.observations or (tuple(OBSERVATIONS) if cfg.all else ("symbolic",)),
        rtc_s_sweep=cfg.rtc_s_sweep or cfg.all,
    )


def sweep_chunk(
    caches: list[PolicyCache],
    settings: list[Setting],
    tasks: list[str],
    methods: list[str],
    skipped: Mapping[tuple[str, str], str],
) -> int:
    """The chunk size H every checkpoint of the sweep shares (ValueError naming two that
    differ: one sweep compares methods at one H; run one sweep per H)."""
    from vlash.policies import pretrained

    seen: dict[int, Path] = {}
    for cache in caches:
        for st in settings:
            for t in tasks:
                for name in methods:
                    if (st.tag, name) in skipped:
                        continue
                    path = cache.find(t, method(name).variant, st)
                    seen.setdefault(pretrained.read_meta(path).horizon, path)
    if len(seen) > 1:
        (h1, p1), (h2, p2) = list(seen.items())[:2]
        raise ValueError(
            f"checkpoints of two chunk sizes in one sweep: {p1} (H={h1}), {p2} (H={h2})"
        )
    return next(iter(seen), HORIZON)


def corrector_cost(
    caches: list[PolicyCache],
    settings: list[Setting],
    tasks: list[str],
    methods: list[str],
    rows: list[dict],
    skipped: Mapping[tuple[str, str], str] = {},  # noqa: B006 (read only)
) -> dict[str, Any]:
    """The A2C2 head's cost on the tick budget, for the JSON's top level: p50 / p99 at batch 1
    (a robot; `a2c2.time_per_tick` on the first head of the sweep, in this process) and
    the median of the sweep's per-point p50 / p99 (every env of a point in one call)."""
    from vlash.policies import a2c2

    head = next(
        (
            c.corrector(t, method(m), st)
            for c in caches[:1]
            for st in settings
            for t in tasks[:1]
            for m in methods
            if method(m).corrector and (st.tag, m) not in skipped
        ),
        None,
    )
    if head is None:
        return {"corrector_ms_p50": None, "corrector_ms_p99": None}
    one = a2c2.time_per_tick(head, batch=1)
    return {
        "corrector_ms_p50": one["p50_ms"],
        "corrector_ms_p99": one["p99_ms"],
        "corrector_cost": {
            "batch_1": one,
            "note": "corrector_ms_p50/p99: batch 1 (a robot), this process, the first head of "
            "the sweep; sweep_batched: the median over points of the per-point p50/p99 with "
            "every env of the point in one call",
            "sweep_batched_p50_ms": _pooled_ms(rows, "corrector_ms_p50"),
            "sweep_batched_p99_ms": _pooled_ms(rows, "corrector_ms_p99"),
        },
    }


def parse_action_noise(items: list[str]) -> dict[str, float]:
    """`--action_noise` values -> suite -> noise: a bare number sets every suite, SUITE=X
    one suite (later items win). ValueError names the valid form."""
    out: dict[str, float] = dict.fromkeys(SUITES, 0.0)
    for item in items:
        suite, sep, value = item.rpartition("=")
        if sep and suite not in SUITES:
            raise ValueError(f"--action_noise {item!r}: unknown suite; valid: {list(SUITES)}")
        try:
            x = float(value)
        except ValueError:
            raise ValueError(
                f"--action_noise {item!r}: expected a number or SUITE=NUMBER"
            ) from None
        out.update({suite: x} if sep else dict.fromkeys(SUITES, x))
    return out


def settings_of(
    suites: list[str],
    kinds: list[str],
    observations: list[str],
    latency_models: list[str] = ["fixed"],  # noqa: B006 (read only)
) -> list[Setting]:
    """Every combination of the requested axes (ValueError for an unknown value)."""
    return [
        Setting(s, k, o, lm)  # type: ignore[arg-type]
        for s in suites
        for k in kinds
        for o in observations
        for lm in latency_models
    ]


@dataclass(frozen=True)
class DelaysBenchConfig:
    """`vlash bench delays`: success vs inference delay on the dynamic tasks, every async
    method of the sweep registry on equal terms."""

    quick: bool = False  # 64 rollouts per point, K in 2,4,7
    study: int | None = option(
        None,
        bare=8,
        help="the equal-terms comparison (docs/results/bench_methods.json) on its shipped "
        f"checkpoints of chunk size H (bare --study: 8; of {list(STUDY['chunks'])}): "
        f"{STUDY['tasks']} on the dynamics suite, training seeds {STUDY['seeds']} pooled, "
        f"every method of STUDY_METHODS, latency models {STUDY['latency_models']}, Δ up to "
        f"H's d_max ({ {h: c['delays'] for h, c in STUDY['chunks'].items()} }); with --quick: "
        f"{STUDY['quick_n']} rollouts per seed and point, every other Δ, at H = 8 delta and "
        "absolute actions (the full study: --action_kinds=absolute --latency_models=fixed for "
        "the absolute one). Options given explicitly still override it",
    )
    n: int | None = None  # rollouts per point (default 1024)
    tasks: tuple[str, ...] | None = option(None, help=f"default: {','.join(sorted(_tasks.TASKS))}")
    methods: tuple[str, ...] | None = option(
        None,
        help=f"default: {','.join(DEFAULT_METHODS)}. Valid: {_methods.describe(SWEEP_METHODS)}",
    )
    delays: tuple[int, ...] = DELAYS  # inference delays Δ in control steps
    horizons: tuple[int, ...] | None = None  # execution horizons K of the horizon panel
    horizon_delay: int = HORIZON_PANEL_DELAY  # Δ of the horizon panel
    suites: tuple[str, ...] | None = option(None, help=f"of {list(SUITES)}; default kinematic")
    action_kinds: tuple[str, ...] | None = option(
        None, help=f"of {list(ACTION_KINDS)}; default delta"
    )
    observations: tuple[str, ...] | None = option(
        None, help=f"of {list(OBSERVATIONS)}; default symbolic"
    )
    action_noise: tuple[str, ...] | None = option(
        None,
        help="env action noise in evaluation, must match the checkpoints' demos (default 0): "
        "one value for every suite and/or SUITE=VALUE (e.g. dynamics=0.1)",
    )
    latency_models: tuple[str, ...] | None = option(
        None,
        help=f"of {list(LATENCY_MODELS)} (vlash.sim.latency): fixed Δ per point, or each "
        "inference's delay drawn around Δ, the engine planning with its measured p90",
    )
    rtc_s_sweep: bool = False  # PI's sweep: naive and the RTC methods at every s in [max(Δ,1), H-Δ]
    all: bool = option(
        False,
        help="every method, suite, action kind and observation, and the s sweep (options "
        "given explicitly still restrict it)",
    )
    checkpoints: tuple[str, ...] | None = option(
        None,
        help="checkpoint directories, one per training seed: every point runs with each and "
        "the rows pool them (default: outputs/delays/checkpoints where it has a checkpoint, "
        "else the shipped ones)",
    )
    disturbance: float = DISTURBANCE  # task disturbance level; must match the checkpoints' demos
    out: str = "outputs/delays"  # where delays.{csv,json,png} and the partial log go
    json: str | None = None  # also write the JSON here
    seed: int = 0  # env seed of every point (the same for every method)
    jobs: int = 2  # worker processes (1 torch thread each)
    resume: bool = option(
        False,
        help="reuse the points already in <out>/delays.partial.jsonl (same n) and run the rest",
    )


PROG = "vlash bench delays"


def quick_study(cfg: DelaysBenchConfig, argv: list[str]) -> int:
    """`--study --quick` with nothing restricted: the symbolic study (dynamics suite, delta
    and absolute) and its image part (kinematic suite, frames) as two sweeps, merged into one
    JSON (`methods_report.merge`) at `<out>/delays.json` and `--json`."""
    import json

    from vlash.bench import methods_report

    out = Path(cfg.out)
    files = []
    for obs in ("symbolic", "image"):
        part = out / obs
        code = main([*argv, f"--observations={obs}", f"--out={part}", f"--json={part}.json"])
        if code:
            return code
        files.append(Path(f"{part}.json"))
    merged = methods_report.merge(
        [json.loads(f.read_text()) for f in files], [f.name for f in files]
    )
    write_json(out / "delays.json", merged)
    if cfg.json:
        write_json(cfg.json, merged)
    print(
        f"\nquick study: {len(merged['results'])} rows ({', '.join(f.name for f in files)}) -> {out / 'delays.json'}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    import sys

    from vlash.sim import tasks as _tasks

    argv = list(sys.argv[1:] if argv is None else argv)
    given = parse(DelaysBenchConfig, argv, prog=PROG)
    whole = (given.observations, given.tasks, given.checkpoints) == (None, None, None)
    if given.study is not None and given.quick and whole:
        return quick_study(given, argv)
    try:
        cfg = resolve(given)
    except ValueError as e:
        raise usage_error(PROG, str(e)) from None
    assert cfg.n is not None  # resolve() fills it
    tasks, methods = list(cfg.tasks or ()), list(cfg.methods or ())
    suites = list(cfg.suites or ())
    checkpoints = list(cfg.checkpoints) if cfg.checkpoints else None
    try:
        for t in tasks:
            _tasks.task_classes(t)
        for name in methods:
            method(name)
        settings = settings_of(
            suites,
            list(cfg.action_kinds or ()),
            list(cfg.observations or ()),
            list(cfg.latency_models or ()),
        )
        if any(d < 0 for d in cfg.delays) or cfg.horizon_delay < 0:
            raise ValueError("delays must be >= 0")
        if cfg.n < 1 or cfg.jobs < 1:
            raise ValueError("--n and --jobs must be >= 1")
        noise = parse_action_noise(list(cfg.action_noise or ()))
        if cfg.disturbance < 0 or min(noise.values()) < 0:
            raise ValueError("--disturbance and --action_noise must be >= 0")
        caches = policy_caches(checkpoints, cfg.disturbance, noise)
        policies = caches[0]
        skipped: dict[tuple[str, str], str] = {}
        """(setting tag, method) -> why it cannot run there (left out, and said)."""
        for st in settings:
            for name in methods:
                if st.observation == "image" and method(name).variant not in IMAGE_VARIANTS:
                    skipped[(st.tag, name)] = (
                        f"no {method(name).variant} image checkpoints (vlash.bench.image_train "
                        f"trains {' and '.join(IMAGE_VARIANTS)})"
                    )
                elif st.observation == "image" and method(name).corrector:
                    skipped[(st.tag, name)] = "no A2C2 heads for the image checkpoints"
        # fail before running anything if a checkpoint is missing (all of them, with the
        # commands that train them) or recorded with other demo settings
        commands, count = [], 0
        for cache in caches:
            for st in settings:
                bases: dict[tuple[str, str], None] = {}
                heads: dict[tuple[str, str], None] = {}
                for t in tasks:
                    for name in methods:
                        m = method(name)
                        if (st.tag, name) in skipped:
                            continue
                        try:
                            cache.find(t, m.variant, st)
                        except FileNotFoundError:
                            bases[(t, m.variant)] = None
                        else:
                            if m.corrector:
                                try:
                                    cache.find_corrector(t, m, st)
                                except FileNotFoundError:
                                    heads[(t, name)] = None
                        if m.corrector and (t, m.variant) in bases:
                            heads[(t, name)] = None
                if bases or heads:
                    count += len(bases) + len(heads)
                    pairs = [*bases, *heads]
                    commands.append(
                        cache.train_command(
                            list(dict.fromkeys(t for t, _ in pairs)),
                            list(dict.fromkeys(v for _, v in bases)) or ["plain"],
                            st,
                            list(dict.fromkeys(n for _, n in heads)),
                        )
                    )
        if commands:
            roots = " / ".join(" or ".join(map(str, c.roots)) for c in caches)
            raise FileNotFoundError(
                f"{count} checkpoint(s) missing under {roots} (A2C2 heads counted); train them with "
                "(checkpoints already there are reused):\n  " + "\n  ".join(commands)
            )
        chunk = sweep_chunk(caches, settings, tasks, methods, skipped)
        points = grid(
            methods,
            list(cfg.delays),
            list(cfg.horizons or ()),
            cfg.horizon_delay,
            cfg.rtc_s_sweep,
            chunk,
        )
        for st in settings:
            for t in tasks:
                for name in methods:
                    if (st.tag, name) in skipped:
                        continue
                    why = policies.unsupported(t, method(name), st)
                    if why is not None:
                        skipped[(st.tag, name)] = why
                    else:
                        for cache in caches:
                            cache.get(t, method(name), st)
    except (ValueError, FileNotFoundError) as e:
        raise usage_error(PROG, str(e)) from None
    for (tag, name), why in skipped.items():
        print(f"note: {name} is left out of {tag}: {why}")

    import json

    from tqdm import tqdm

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    partial = out / "delays.partial.jsonl"
    results: list[dict] = []
    wanted = {
        (st.tag, name, d, k, i)
        for st in settings
        for name, d, k in points
        for i in range(len(caches))
    }

    def point_key(r: dict) -> tuple:
        st = Setting(
            r.get("suite", "kinematic"),
            r.get("action_kind", "delta"),
            r.get("observation", "symbolic"),
            r.get("latency_model", "fixed"),
        )
        return (st.tag, r["method"], r["delay"], r["horizon"], r.get("checkpoint_set", 0))

    if cfg.resume and partial.is_file():
        for line in partial.read_text().splitlines():
            r = json.loads(line)
            same = (
                r["n"] == cfg.n
                and r.get("disturbance", 1.0) == cfg.disturbance
                and r.get("action_noise", 0.0) == noise[r.get("suite", "kinematic")]
            )
            if same and r["task"] in tasks and point_key(r) in wanted:
                results.append(r)
    elif partial.exists():
        partial.unlink()
    done = {(point_key(r), r["task"]) for r in results}
    items: list[Item] = [
        (st, t, name, d, k, i)
        for st in settings
        for t in tasks
        for name, d, k in points
        for i in range(len(caches))
        if ((st.tag, name, d, k, i), t) not in done and (st.tag, name) not in skipped
    ]
    resumed = len(results)
    fresh: list[dict] = []
    log = partial.open("a")

    def record(r: dict) -> None:
        results.append(r)
        fresh.append(r)
        log.write(json.dumps(r) + "\n")
        log.flush()

    def label(r: dict) -> str:
        return f"{r['suite']}/{r['action_kind']}/{r['observation']} {r['task']} {r['method']} Δ={r['delay']} K={r['horizon']}"

    start = time.perf_counter()
    bar = tqdm(total=len(items), desc=f"bench delays (jobs={cfg.jobs})", unit="pt")
    if cfg.jobs <= 1:
        _init_worker(checkpoints, cfg.disturbance, noise)
        for item in items:
            st, t, name, d, k, i = item
            bar.set_postfix_str(f"{st.tag} {t} {name} Δ={d} K={k} set {i}")
            record(_point(item, cfg.n, cfg.seed))
            bar.update()
    else:
        import multiprocessing as mp
        import os
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(
            cfg.jobs,
            mp_context=mp.get_context("spawn"),
            initializer=_init_worker,
            initargs=(checkpoints, cfg.disturbance, noise, os.getpid()),
        ) as pool:
            futures = [pool.submit(_point, item, cfg.n, cfg.seed) for item in items]
            for fut in futures:
                record(fut.result())
                bar.set_postfix_str(label(results[-1]))
                bar.update()
    bar.close()
    log.close()
    wall = time.perf_counter() - start
    per_set = results
    results = _report.pool_seeds(per_set)
    means = task_means(results)
    everything = results + means
    env_steps = sum(r["env_steps"] for r in fresh)
    calls = sum(r["policy_calls"] for r in fresh)
    throughput = {
        "note": "points run by this invocation only (resumed points excluded)",
        "points": len(fresh),
        "resumed_points": resumed,
        "wall_s": wall,
        "cpu_s": sum(r.get("cpu_s", 0.0) for r in fresh),
        "env_steps": env_steps,
        "env_steps_per_s": env_steps / max(wall, 1e-9),
        "policy_calls": calls,
        "policy_calls_per_s": calls / max(wall, 1e-9),
        "policy_queries_per_s": sum(r["policy_calls"] * r["n"] for r in fresh) / max(wall, 1e-9),
    }
    keys = [
        "suite",
        "action_kind",
        "observation",
        "task",
        "method",
        "variant",
        "delay",
        "horizon",
        "s",
        "success_rate",
        "ci95",
        "n",
        "boundary_jump",
        "jerk_rms",
    ]
    with open(out / "delays.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(everything)
    pngs = [plot(everything, out / "delays.png", tasks, methods, cfg, chunk, settings[0])]
    for st in settings[1:]:
        pngs.append(plot(everything, out / f"delays_{st.tag}.png", tasks, methods, cfg, chunk, st))
    targets = {st.tag: summary(everything, cfg, st) for st in settings}
    payload = {
        "config": {
            "n": cfg.n,
            "tasks": tasks,
            "methods": methods,
            "delays": list(cfg.delays),
            "horizons": list(cfg.horizons or ()),
            "horizon_delay": cfg.horizon_delay,
            "quick": cfg.quick,
            "all": cfg.all,
            "rtc_s_sweep": cfg.rtc_s_sweep,
            "seed": cfg.seed,
            "disturbance": cfg.disturbance,
            "action_noise": {st: noise[st] for st in suites},
            "H": chunk,
            "suites": suites,
            "action_kinds": list(cfg.action_kinds or ()),
            "observations": list(cfg.observations or ()),
            "checkpoint_sets": len(caches),
            "checkpoints": {
                f"{st.tag}/{t}/{m}": [
                    c.get(t, method(m), st)[1].to_dict()["training"] for c in caches
                ]
                for st in settings
                for t in tasks
                for m in methods
                if (st.tag, m) not in skipped
            },
            "skipped": {f"{tag}/{name}": why for (tag, name), why in skipped.items()},
            "checkpoint_dirs": {
                f"{st.tag}/{t}/{v}": [c.checkpoint_id(t, v, st) for c in caches]
                for (t, v, st) in policies.paths
            },
        },
        "methods": {k: v.to_dict() for k, v in METHODS.items() if k in methods},
        **corrector_cost(caches, settings, tasks, methods, per_set, skipped),
        "machine": machine(),
        "throughput": throughput,
        "targets": targets if len(settings) > 1 else targets[settings[0].tag],
        "results": everything,
    }
    write_json(out / "delays.json", payload)
    if cfg.json:
        write_json(cfg.json, payload)
    sync = _sync(methods)
    for st in settings:
        where = st.row()
        head = f"{st.tag}, mean over {len(tasks)} tasks"
        for panel, text in _report.panel_tables(
            everything,
            methods,
            delays=list(cfg.delays),
            horizon_delay=cfg.horizon_delay,
            max_horizon=chunk,
            sync=sync,
            where=where,
        ):
            print(f"\n{head}, panel {panel}, n={cfg.n} per task:")
            print(text)
        for metric in ("boundary_jump", "jerk_rms"):
            print(f"\n{head}, {metric} (delay panel):")
            print(
                _report.metric_table(
                    everything,
                    methods,
                    delays=list(cfg.delays),
                    metric=metric,
                    sync=sync,
                    where=where,
                )
            )
        if cfg.rtc_s_sweep:
            for name in methods:
                sweep = _report.s_sweep_table(
                    everything, name, delays=list(cfg.delays), max_horizon=chunk, where=where
                )
                if sweep is not None and METHODS[name].mode in S_SWEEP_MODES:
                    print(f"\n{head}, {name} success vs execution horizon s (PI's sweep):")
                    print(sweep)
    print(
        f"\n{throughput['env_steps_per_s']:.0f} env steps/s, "
        f"{throughput['policy_calls_per_s']:.2f} batched policy calls/s "
        f"({throughput['policy_queries_per_s']:.0f} per-env queries/s), wall {wall:.1f} s"
    )
    print("targets:", payload["targets"])
    print(f"wrote {out / 'delays.csv'}, {out / 'delays.json'}, {', '.join(map(str, pngs))}")
    return 0
