"""`vlash bench manipulation`: success and completion time vs delay and action quantization
on the MuJoCo manipulation suite (`vlash.sim.manip`: pick_place, stack, sort; camera images,
absolute joint targets, a discrete gripper), every rollout run by the runtime engine under
the simulated clock (batched: one MjData per env, inference takes exactly Δ ticks).

Grid: methods x Δ in `DELAYS` x q in `QUANTIZATIONS` (the engine's `quantization`: the
chunk of H = 16 actions is executed as ceil(H/q) macro-actions), execution horizon
K = max(Δ, `EXECUTION_HORIZON`) = 5 macro-actions per chunk for every method, the paper's
LIBERO setting (`--min_k N`: max(Δ, N); `--min_k 1` is its Kinetix setting, K = max(Δ, 1)).
Methods (`METHODS`: engine mode, checkpoint variant):

    sync              engine sync: the robot waits Δ ticks for every chunk, plain checkpoint
    naive             engine naive (chunk from the observation at request time, its first Δ
                      actions skipped), plain checkpoint
    rtc               engine rtc (exact RTC guided sampling), plain checkpoint; with q > 1
                      the pending macro-actions are handed back in the policy's own steps
                      (`vlash.core.quantize.dequantize`), where RTC's frozen prefix lives
    vlash             engine vlash (state rolled forward over the pending actions), checkpoint
                      fine-tuned with offsets + shared observation (Δmax = 3)
    vlash_no_offsets  engine vlash with the plain checkpoint (the ablation)
    vlash_lag         vlash with the servos' lag in the roll-forward (`SERVO_GAIN`, fitted
                      by vlash.core.calibrate on the demos) instead of "state = last target"

Policies: the small VLA (front camera 48 px + joint state + instruction; spatial-softmax
keypoint image encoder), fine-tuned with `vlash train`
(configs/train/small_vla_manip_{plain,offsets}.yaml) on `DEMO_EPISODES` scripted-expert
demonstrations per task with DART-style drift (`DEMO_DRIFT`), recorded as a LeRobotDataset
v3.0 with video, its encoder first pre-trained on simulator labels
(`vlash.sim.manip.encoder_pretrain`). Both variants ship as package data for two training
seeds (`SHIPPED_CHECKPOINT_SETS`, seed0 and seed1); `--train` records the demos, pre-trains
and retrains them (`--train_seeds`). LeRobot's SmolVLA (`--policies smolvla`): trained from
scratch with the same trainer (configs/train/smolvla_manip_{plain,offsets}.yaml, a small
local SmolVLM: `vlash.sim.manip.smolvla_base`; pretrained weights are not reachable
offline), run through LeRobot's processors and `LeRobotChunkPolicy` (exact RTC included);
no checkpoints ship, so it needs `--train` or `--checkpoints` with smolvla-{plain,offsets}.

Training seeds: one checkpoint pair is one draw. Two runs of the same config on the same
demos, differing only in the training seed, scored 18.8 % and 59.4 % on pick_place at Δ=0
(n = 32 each), far more than the ±17-point episode CI. So every point runs with every
checkpoint set (`--checkpoints A,B`, the same initial layouts for each) and a row pools
them: success over all n = envs x sets episodes, `per_set` the rate of each set. `ci95` is
the binomial interval over the pooled episodes; the training-seed spread is `per_set`.

Rows of `results`: {task, method, mode, variant, delay, q, K, n, success_rate, ci95,
completion_ticks, completion_s} (completion: mean over the successful envs of the tick the
task was completed at, and that in seconds at the task's 20 fps), plus `targets` (the issue's
three comparisons, computed from the rows) and a PNG of success and completion time vs q.
`--quick`: the shipped checkpoint sets, Δ in {0, 2}, q in {1, 2}, 8 episodes a point (the
small VLA: 4 envs per set, on pick_place only; the planner: 8 envs on all three tasks).

A grid split over several runs (by methods or tasks, e.g. one per core) is joined with
`vlash bench manipulation merge A.json B.json ... --out FILE.json` (`merge`): rows
concatenated, task means, targets and plot recomputed, each run's grid and command under
`runs`.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlash.cli_args import option, parse, usage_error
from vlash.report import machine, table, write_json
from vlash.runtime import methods as _methods
from vlash.runtime.methods import Method

TASKS = ("pick_place", "stack", "sort")
DELAYS = (0, 1, 2, 3)
QUANTIZATIONS = (1.0, 1.5, 2.0, 3.0)
VARIANTS = ("plain", "offsets")
TRAIN_SEEDS = (0, 1)
"""Training seeds of the shipped checkpoint sets, and what `--train` trains by default."""
SHIPPED_CHECKPOINT_SETS = tuple(
    Path(__file__).resolve().parent.parent / "assets" / "manip" / f"seed{t}" for t in TRAIN_SEEDS
)
"""small_vla-{plain,offsets} per training seed (otherwise identical runs; module docstring)."""
CONFIGS = Path(__file__).resolve().parents[3] / "configs" / "train"
"""The training configs (present in a source checkout)."""
DEFAULT_OUT = Path("outputs/manip")


MANIP_METHODS = ("sync", "naive", "rtc", "vlash", "vlash_no_offsets", "vlash_lag")
"""The registry's methods this suite runs (`vlash.runtime.methods`; vlash_lag: the roll-forward
models the servos' lag, `SERVO_GAIN`, instead of taking the last pending target as the
state). A2C2 heads read observation vectors: the camera-only manipulation policies have none."""
METHODS: dict[str, Method] = {n: _methods.METHODS[n] for n in MANIP_METHODS}

SERVO_GAIN = (0.708, 0.707, 0.766, 0.722, 0.383, 1.0)
"""Per action dim, the fraction of the gap to its target each joint closes per tick
(s += gain · (target - s)): fitted by `vlash.core.calibrate.fit_gain` on 190 expert
demonstrations without drift (a property of the simulated servos, not of the demos; rms
roll-forward error over Δ = 1 tick: 0.31-0.42 of the motion with the last target as the
state, 0.03-0.06 with these gains; the gripper is discrete, 1)."""


EXECUTION_HORIZON = 5
"""K for every method at Δ <= 5: the paper's LIBERO setup (K = 5, after π0.5). A learned
chunk policy re-planning every tick (K = 1) flips between the modes of its samples; naive
and RTC need K + Δ <= ceil(H / q), so at q = 3 (6 macro-actions) they run at Δ <= 1 only."""


DEMO_EPISODES = 160
"""Expert demonstrations per task behind the shipped checkpoints."""
DEMO_DRIFT = 0.15
"""`ExpertConfig.drift` of those demonstrations (rad): DART-style disturbances in the free
moves, so the policy learns to find the cube in the image (see `ExpertConfig.drift`)."""


def execution_horizon(delay: int, min_k: int = EXECUTION_HORIZON) -> int:
    """K macro-actions executed per chunk: max(Δ, min_k) (with min_k = 1 the inference lands
    as the K run out; a larger min_k commits to more of each chunk, `--min_k`)."""
    return max(delay, min_k)


POLICIES = ("small_vla", "planner", "smolvla")
DEFAULT_POLICIES = ("small_vla", "planner")
"""What runs without --policies: the policies with shipped checkpoints (or none needed)."""
LEARNED = ("small_vla", "smolvla")
"""Policies loaded from checkpoint sets (dirs with {policy}-{plain,offsets})."""
PLANNER_METHODS = ("sync", "naive", "vlash", "vlash_lag")
"""The planner has no RTC guidance, and no checkpoint variants (vlash_no_offsets = vlash)."""


def runnable(
    method: str,
    delay: int,
    q: float,
    horizon: int = 16,
    policy: str = "small_vla",
    min_k: int = EXECUTION_HORIZON,
) -> bool:
    """Whether the engine runs this point: naive / RTC need K + Δ <= ceil(H / q); the
    planner only in `PLANNER_METHODS`."""
    m = METHODS[method]
    if policy == "planner" and method not in PLANNER_METHODS:
        return False
    macro = math.ceil(horizon / q - 1e-9)
    k = execution_horizon(delay, min_k)
    return not (m.mode in ("naive", "rtc") and k + delay > macro)


def evaluate(
    task: Any,
    policy: Any,
    method: str,
    delay: int,
    q: float,
    *,
    seed: int,
    trained_offsets: tuple[int, ...] | None,
    policy_name: str = "small_vla",
    min_k: int = EXECUTION_HORIZON,
) -> dict[str, Any]:
    """One grid point on `task` (a `ManipTask` batch): reset with `seed`, run every env to
    the end under the engine, read success and completion ticks."""
    import torch

    from vlash.core.rollforward import ActionRollForward
    from vlash.runtime.clock import SimClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.workers import SimulatedDelayWorker
    from vlash.sim.sweep_report import ci95

    m = METHODS[method]
    k = execution_horizon(delay, min_k)
    torch.manual_seed(seed)  # LeRobot policies sample their noise from the global RNG
    engine = Engine(
        task,
        SimulatedDelayWorker(policy, delay),
        EngineConfig(
            mode=m.mode,
            execution_horizon=k,
            quantization=q,
            trained_offsets=trained_offsets if m.mode == "vlash" else None,
            record_states=False,
        ),
        SimClock(fps=float(task.fps)),
        ActionRollForward(policy.action_space.with_units(gain=SERVO_GAIN))
        if m.estimator == "lag"
        else None,
    )
    t0 = time.perf_counter()
    engine.run(task.config.episode_steps + 1, seed=seed)
    wall = time.perf_counter() - t0
    success = task.success()
    ticks = task.completion_ticks()
    n = int(success.size)
    rate = float(success.mean())
    done_ticks = float(ticks[success].mean()) if success.any() else float("nan")
    return {
        "task": task.name,
        "policy": policy_name,
        "method": method,
        "mode": m.mode,
        "variant": m.variant,
        "delay": delay,
        "q": q,
        "K": k,
        "n": n,
        "success_rate": rate,
        "ci95": ci95(rate, n),
        "completion_ticks": done_ticks,
        "completion_s": done_ticks / task.fps,
        "wall_s": round(wall, 2),
    }


def checkpoint_dir(root: Path, variant: str, policy: str = "small_vla") -> Path:
    return root / f"{policy}-{variant}"


def load_policies(
    root: Path, seed: int = 0, policy: str = "small_vla"
) -> dict[str, tuple[Any, tuple[int, ...]]]:
    """variant -> (the learned policy, its trained offsets). small_vla seeds its own sampling
    noise; smolvla (LeRobot) draws from torch's global RNG, seeded per point (`evaluate`)."""
    from vlash.policies import pretrained

    out = {}
    for variant in VARIANTS:
        d = checkpoint_dir(root, variant, policy)
        if not d.exists():
            raise FileNotFoundError(
                f"no {policy} checkpoint at {d}: train it (`vlash bench manipulation --train "
                f"--policies {policy}`) or pass --checkpoints with the dirs that hold it"
            )
        kw: dict[str, Any] = {"seed": seed} if policy == "small_vla" else {}
        loaded, meta = pretrained.load(d, **kw)
        out[variant] = (loaded, tuple(meta.trained_offsets))
    return out


def pool(rows: list[dict[str, Any]], fps: float) -> dict[str, Any]:
    """One point's rows from several checkpoint sets (same layouts) as one row: success over
    every episode, completion over every successful one, `per_set` each set's rate."""
    from vlash.sim.sweep_report import ci95

    n = sum(r["n"] for r in rows)
    wins = [round(r["success_rate"] * r["n"]) for r in rows]
    total = sum(wins)
    ticks = (
        sum(w * r["completion_ticks"] for w, r in zip(wins, rows, strict=True) if w > 0) / total
        if total
        else float("nan")
    )
    rate = total / n
    return {
        **rows[0],
        "n": n,
        "success_rate": rate,
        "ci95": ci95(rate, n),
        "completion_ticks": ticks,
        "completion_s": ticks / fps,
        "wall_s": round(sum(r["wall_s"] for r in rows), 2),
        "per_set": [r["success_rate"] for r in rows],
    }


def sweep(
    checkpoints: Path | tuple[Path, ...] | list[Path],
    tasks: tuple[str, ...] | dict[str, tuple[str, ...]],
    methods: tuple[str, ...],
    delays: tuple[int, ...],
    quantizations: tuple[float, ...],
    num_envs: int | dict[str, int],
    seed: int = 0,
    log: bool = True,
    episode_steps: int | None = None,
    policies: tuple[str, ...] = DEFAULT_POLICIES,
    min_k: int = EXECUTION_HORIZON,
) -> list[dict[str, Any]]:
    """Every runnable (policy, task, method, Δ, q) point; the same seed (initial layouts)
    for all. policies: "small_vla" / "smolvla" (the checkpoints: `LEARNED`) and / or
    "planner" (the scripted chunk planner, `vlash.sim.manip.planner`, the ceiling of a
    policy that plans correctly; it reads no image, so its envs do not render). tasks: one
    tuple for every policy, or a tuple per policy. num_envs: per task and checkpoint set, one
    for all or one per policy. checkpoints: one dir with {policy}-{plain,offsets}, or several
    (one per training seed): each learned point runs with every set and the rows are pooled
    (`pool`)."""
    from vlash.sim.manip.planner import ManipPlanner
    from vlash.sim.manip.tasks import ManipConfig, make_manip_task

    sets = [Path(checkpoints)] if isinstance(checkpoints, (str, Path)) else list(checkpoints)
    if not sets:
        raise ValueError("no checkpoint set given")
    steps = {} if episode_steps is None else {"episode_steps": episode_steps}
    learned = {p: [load_policies(c, seed, p) for c in sets] for p in policies if p in LEARNED}
    rows = []
    for pname in policies:
        names = tasks.get(pname, ()) if isinstance(tasks, dict) else tasks
        for name in names:
            config = ManipConfig(render=pname != "planner", **steps)
            envs = num_envs[pname] if isinstance(num_envs, dict) else num_envs
            task = make_manip_task(name, envs, seed=seed, config=config)
            try:
                for method in methods:
                    if pname == "planner":
                        runs: list[tuple[Any, tuple[int, ...] | None]] = [
                            (ManipPlanner(name, fps=task.fps), None)
                        ]
                    else:
                        runs = [v[METHODS[method].variant] for v in learned[pname]]
                    for delay in delays:
                        for q in quantizations:
                            if not runnable(method, delay, q, runs[0][0].horizon, pname, min_k):
                                continue
                            per_set = [
                                evaluate(
                                    task,
                                    policy,
                                    method,
                                    delay,
                                    q,
                                    seed=seed,
                                    trained_offsets=offsets,
                                    policy_name=pname,
                                    min_k=min_k,
                                )
                                for policy, offsets in runs
                            ]
                            row = pool(per_set, float(task.fps))
                            rows.append(row)
                            if log:
                                spread = (
                                    " per set " + "/".join(f"{x:.2f}" for x in row["per_set"])
                                    if len(per_set) > 1
                                    else ""
                                )
                                print(
                                    f"{name:10s} {pname:9s} {method:16s} Δ={delay} q={q:g}: "
                                    f"success {row['success_rate']:.2f} ± {row['ci95']:.2f}"
                                    f"{spread}, completion {row['completion_s']:.2f} s "
                                    f"({row['wall_s']:.1f} s wall)",
                                    flush=True,
                                )
            finally:
                task.close()
    return rows


def task_mean_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (method, Δ, q): success and completion averaged over the tasks that ran it."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["policy"], r["method"], r["delay"], r["q"]), []).append(r)
    out = []
    for (policy, method, delay, q), rs in groups.items():
        ci = [r["ci95"] for r in rs]
        comp = [r["completion_s"] for r in rs if not math.isnan(r["completion_s"])]
        out.append(
            {
                "task": "mean",
                "policy": policy,
                "method": method,
                "delay": delay,
                "q": q,
                "n": sum(r["n"] for r in rs),
                "success_rate": float(np.mean([r["success_rate"] for r in rs])),
                "ci95": float(np.sqrt(np.sum(np.square(ci)))) / len(ci),
                "completion_s": float(np.mean(comp)) if comp else float("nan"),
                "tasks": len(rs),
            }
        )
    return out


def _find(rows: list[dict[str, Any]], **where: Any) -> dict[str, Any] | None:
    for r in rows:
        if all(r.get(k) == v for k, v in where.items()):
            return r
    return None


REFERENCE_FLOOR = 0.5
"""A target whose reference (sync) succeeds less often than this is n/a (met None): the
policy cannot do the task, so "within 3 points" would compare two failures."""


def _verdict(ok: bool, reference: float) -> bool | None:
    return None if reference < REFERENCE_FLOOR else ok


def targets(rows: list[dict[str, Any]], means: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The issue's three targets, each with the numbers it compares and met / missed
    (None where a point did not run, or the reference fails: `REFERENCE_FLOOR`)."""
    out: list[dict[str, Any]] = []
    v = _find(means, method="vlash", delay=2, q=1.0)
    s = _find(means, method="sync", delay=0, q=1.0)
    if v and s:
        gap = s["success_rate"] - v["success_rate"]
        out.append(
            {
                "target": "vlash Δ=2 within 3 points of sync Δ=0 (mean over tasks, q=1)",
                "vlash": v["success_rate"],
                "sync": s["success_rate"],
                "gap_points": 100 * gap,
                "met": _verdict(bool(gap <= 0.03), s["success_rate"]),
            }
        )
    for d in sorted({r["delay"] for r in rows if r["delay"] > 0}):
        v = _find(rows, task="pick_place", method="vlash", delay=d, q=2.0)
        for sync_delay in sorted({0, d}):
            s = _find(rows, task="pick_place", method="sync", delay=sync_delay, q=1.0)
            if v and s:
                gap = s["success_rate"] - v["success_rate"]
                ratio = v["completion_s"] / s["completion_s"]
                out.append(
                    {
                        "target": f"pick_place: vlash q=2 Δ={d} within 3 points of sync q=1 "
                        f"Δ={sync_delay}, completion <= 0.55x",
                        "vlash": v["success_rate"],
                        "sync": s["success_rate"],
                        "gap_points": 100 * gap,
                        "completion_ratio": ratio,
                        "met": _verdict(bool(gap <= 0.03 and ratio <= 0.55), s["success_rate"]),
                    }
                )
    wins, ties, losses, missing = 0, 0, 0, []
    for r in rows:
        if r["method"] != "vlash" or r["q"] < 1.5 or r["delay"] == 0:
            continue
        for other in ("naive", "rtc"):
            o = _find(rows, task=r["task"], method=other, delay=r["delay"], q=r["q"])
            if o is None:
                missing.append(f"{other} {r['task']} Δ={r['delay']} q={r['q']:g}")
                continue
            diff = r["success_rate"] - o["success_rate"]
            wins, ties, losses = wins + (diff > 0), ties + (diff == 0), losses + (diff < 0)
    checked = wins + ties + losses
    out.append(
        {
            "target": "vlash above naive and rtc at every q >= 1.5 (Δ >= 1, every task)",
            "comparisons": checked,
            "above": wins,
            "equal": ties,
            "below": losses,
            "not_run": missing,
            "met": _verdict(
                bool(wins == checked), max((r["success_rate"] for r in rows), default=0)
            )
            if checked
            else None,
        }
    )
    return out


def policy_targets(
    rows: list[dict[str, Any]], means: list[dict[str, Any]], policies: tuple[str, ...]
) -> list[dict[str, Any]]:
    """`targets` per policy, each tagged with its policy (the `targets` field of a run)."""
    out = []
    for x in policies:
        mine = [r for r in rows if r["policy"] == x]
        for g in targets(mine, [r for r in means if r["policy"] == x]):
            out.append({"policy": x, **g})
    return out


MERGE_KEY = ("policy", "task", "method", "delay", "q")
"""A point of the grid: in two inputs of `merge` it is a ValueError."""
MERGE_SHARED = ("horizon", "K", "fps", "seed")
"""Grid settings every input of `merge` must share (the same chunk, K rule, clock and layouts)."""
_DERIVED = ("results", "task_means", "targets", "plots")


def _listed(x: Any) -> list[Any]:
    """A field that older runs wrote as one string and newer ones as a list, as a list."""
    return [] if x is None else [x] if isinstance(x, str) else list(x)


def merge(payloads: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """One results file from several `vlash bench manipulation --json` runs of one grid split
    by methods or tasks (e.g. two runs side by side, one per core): the rows concatenated in
    input order (a point, `MERGE_KEY`, in two inputs is a ValueError, as are inputs whose grid
    settings `MERGE_SHARED` differ), the task means and targets recomputed from the merged
    rows as a single run computes them, every input's own fields but its rows kept under
    `runs` (its grid, command, checkpoints, wall time, machine), `checkpoints` the inputs'
    united, `wall_s` their sum (the runs may have overlapped), `machine` only when every
    input ran on the same one. `plots` is empty: `merge_main` draws them."""
    if not payloads or len(payloads) != len(names):
        raise ValueError("merge needs one name per input, and at least one input")
    first_grid: dict[str, Any] | None = None
    seen: set[tuple] = set()
    rows: list[dict[str, Any]] = []
    for name, pl in zip(names, payloads, strict=True):
        if "grid" not in pl:
            raise ValueError(f"{name} has no grid: not a single `vlash bench manipulation` run")
        grid = pl["grid"]
        if first_grid is None:
            first_grid = grid
        for k in MERGE_SHARED:
            if grid.get(k) != first_grid.get(k):
                raise ValueError(
                    f"{name}: grid {k} = {grid.get(k)!r}, the first input's is {first_grid.get(k)!r}"
                )
        for r in pl["results"]:
            key = tuple(r.get(k) for k in MERGE_KEY)
            if key in seen:
                raise ValueError(f"point {dict(zip(MERGE_KEY, key, strict=True))} is in two inputs")
            seen.add(key)
            rows.append(r)
    policies = tuple(dict.fromkeys(r["policy"] for r in rows))
    means = task_mean_rows(rows)
    out: dict[str, Any] = {
        "benchmark": "manipulation",
        "checkpoints": list(
            dict.fromkeys(c for pl in payloads for c in _listed(pl.get("checkpoints")))
        ),
        "runs": [
            {"file": n, **{k: v for k, v in pl.items() if k not in _DERIVED}}
            for n, pl in zip(names, payloads, strict=True)
        ],
        "results": rows,
        "task_means": means,
        "targets": policy_targets(rows, means, policies),
        "plots": [],
        "wall_s": round(sum(float(pl.get("wall_s") or 0.0) for pl in payloads), 1),
    }
    machines = [pl.get("machine") for pl in payloads]
    if machines[0] is not None and all(m == machines[0] for m in machines):
        out["machine"] = machines[0]
    return out


@dataclass(frozen=True)
class ManipulationMergeConfig:
    """`vlash bench manipulation merge A.json B.json ... --out=FILE.json`: one JSON (and
    plots) from several runs."""

    inputs: tuple[str, ...] = ()  # `vlash bench manipulation --json` files (positional)
    out: str = ""  # the merged JSON (required)
    plot_delay: int = 2  # Δ of the plots (else the largest run)
    no_plot: bool = False  # write no PNG


MERGE_PROG = "vlash bench manipulation merge"


def merge_main(argv: list[str]) -> int:
    """`vlash bench manipulation merge A.json B.json ... --out FILE.json`: `merge`, then one
    PNG per policy beside the output (FILE.png for one policy, FILE-{policy}.png for more)."""
    cfg = parse(ManipulationMergeConfig, argv, prog=MERGE_PROG, positional=("inputs",))
    if not cfg.inputs or not cfg.out:
        raise usage_error(MERGE_PROG, "needs input JSONs and --out=FILE.json")
    inputs, out = [Path(f) for f in cfg.inputs], Path(cfg.out)
    payloads = [json.loads(f.read_text()) for f in inputs]
    try:
        merged = merge(payloads, [f.name for f in inputs])
    except ValueError as e:
        raise usage_error(MERGE_PROG, str(e)) from None
    if not cfg.no_plot:
        rows = merged["results"]
        delays = sorted({r["delay"] for r in rows})
        delay = cfg.plot_delay if cfg.plot_delay in delays else max(delays)
        policies = list(dict.fromkeys(r["policy"] for r in rows))
        for x in policies:
            png = (
                out.with_suffix(".png")
                if len(policies) == 1
                else out.with_name(f"{out.stem}-{x}.png")
            )
            png.parent.mkdir(parents=True, exist_ok=True)
            plot([r for r in rows if r["policy"] == x], png, delay, title=x)
            merged["plots"].append(str(png))
    write_json(out, merged)
    print(f"{len(merged['results'])} rows from {len(payloads)} runs -> {out}")
    return 0


def plot(rows: list[dict[str, Any]], path: Path, delay: int, title: str = "") -> None:
    """Success (top) and completion time (bottom) vs q per method at Δ = `delay`, one column
    per task and one for the mean; sync at Δ = 0 dotted for reference."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    means = task_mean_rows(rows)
    tasks = sorted({r["task"] for r in rows}, key=lambda t: TASKS.index(t) if t in TASKS else 9)
    cols = [*tasks, "mean"]
    fig, axes = plt.subplots(2, len(cols), figsize=(3.2 * len(cols), 5.6), squeeze=False)
    for j, name in enumerate(cols):
        src = means if name == "mean" else [r for r in rows if r["task"] == name]
        for method in METHODS:
            pts = sorted(
                (r for r in src if r["method"] == method and r["delay"] == delay),
                key=lambda r: r["q"],
            )
            if not pts:
                continue
            qs = [r["q"] for r in pts]
            line = axes[0, j].errorbar(
                qs, [r["success_rate"] for r in pts], yerr=[r["ci95"] for r in pts],
                marker="o", capsize=2, label=method,
            )  # fmt: skip
            axes[1, j].plot(
                qs, [r["completion_s"] for r in pts], marker="o", color=line[0].get_color()
            )
        ref = sorted(
            (r for r in src if r["method"] == "sync" and r["delay"] == 0), key=lambda r: r["q"]
        )
        if ref and delay != 0:
            axes[0, j].plot(
                [r["q"] for r in ref], [r["success_rate"] for r in ref], "k:", label="sync Δ=0"
            )
            axes[1, j].plot([r["q"] for r in ref], [r["completion_s"] for r in ref], "k:")
        axes[0, j].set_title(f"{name} (Δ={delay})")
        axes[0, j].set_ylim(-0.05, 1.05)
        axes[1, j].set_xlabel("quantization q")
    axes[0, 0].set_ylabel("success rate")
    axes[1, 0].set_ylabel("completion time (s)")
    axes[0, -1].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- training the shipped checkpoints ---------------------------------------------------


def train_sets(out: Path, seeds: tuple[int, ...] = TRAIN_SEEDS) -> list[Path]:
    """The checkpoint sets `train` writes: out/checkpoints/seed{N}."""
    return [out / "checkpoints" / f"seed{t}" for t in seeds]


def train(
    out: Path,
    episodes_per_task: int,
    steps: int | None = None,
    seeds: tuple[int, ...] = TRAIN_SEEDS,
    encoder_args: tuple[str, ...] = (),
    policies: tuple[str, ...] = ("small_vla",),
    vision_args: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Record the demonstrations (LeRobotDataset v3.0 at out/dataset), then per learned
    policy in `policies` build its starting point and fine-tune both variants with the
    trainer (`vlash train`'s code path and the configs/train/{policy}_manip_*.yaml configs),
    once per training seed into out/checkpoints/seed{N} (`train_sets`). small_vla: its
    keypoint image encoder pre-trained on simulator labels (out/encoder.safetensors,
    `vlash.sim.manip.encoder_pretrain`; encoder_args: extra flags). smolvla: a LeRobot
    SmolVLA at out/smolvla_base, its vision tower pre-trained the same way
    (`vlash.sim.manip.smolvla_base`; vision_args: extra flags). Existing outputs are
    reused."""
    from vlash.sim.manip import encoder_pretrain as _encoder_pretrain
    from vlash.sim.manip.dataset import record
    from vlash.sim.manip.expert import ExpertConfig
    from vlash.training import trainer
    from vlash.training.config import TrainConfig

    info: dict[str, Any] = {}
    root = out / "dataset"
    if not (root / "meta" / "info.json").exists():
        stats = record(
            root, episodes_per_task=episodes_per_task, expert_config=ExpertConfig(drift=DEMO_DRIFT)
        )
        info["record"] = {
            "expert_success": stats.expert_success,
            "episodes": stats.kept,
            "mean_ticks": stats.mean_ticks,
            "frames": stats.frames,
            "wall_s": round(stats.wall_s, 1),
        }
    start: dict[str, str] = {}
    if "small_vla" in policies:
        encoder = out / "encoder.safetensors"
        if not encoder.exists():
            t0 = time.perf_counter()
            _encoder_pretrain.main(["--out", str(encoder), *encoder_args])
            info["encoder_pretrain_s"] = round(time.perf_counter() - t0, 1)
        start["small_vla"] = f"--policy.init_encoder={encoder}"
    if "smolvla" in policies:
        from vlash.sim.manip import smolvla_base

        base = out / "smolvla_base"
        if not (base / "config.json").exists():
            t0 = time.perf_counter()
            smolvla_base.main(["--dataset", str(root), "--out", str(base), *vision_args])
            info["smolvla_base_s"] = round(time.perf_counter() - t0, 1)
        start["smolvla"] = f"--policy.pretrained_path={base}"
    runs = [
        (t, d, p, v)
        for t, d in zip(seeds, train_sets(out, seeds), strict=True)
        for p in policies
        for v in VARIANTS
    ]
    for train_seed, set_dir, policy, variant in runs:
        args = [
            f"--dataset.root={root}",
            f"--output_dir={checkpoint_dir(set_dir, variant, policy)}",
            start[policy],
            f"--seed={train_seed}",
        ]
        if steps is not None:
            args += [
                f"--steps={steps}",
                f"--save_every={steps}",
                f"--optimizer.decay_steps={steps}",
            ]
        cfg = parse(
            TrainConfig,
            [f"--config_path={CONFIGS / f'{policy}_manip_{variant}.yaml'}", *args],
            prog="vlash bench manipulation --train",
        )
        t0 = time.perf_counter()
        res = trainer.train(cfg)
        info[f"seed{train_seed}/{policy}-{variant}"] = {
            "wall_s": round(time.perf_counter() - t0, 1),
            "final_loss": float(np.mean(res.losses[-100:])) if res.losses else None,
            "steps": res.step,
        }
    return info


@dataclass(frozen=True)
class ManipulationBenchConfig:
    """`vlash bench manipulation`: MuJoCo pick / stack / sort, success and completion time
    vs delay x action quantization."""

    quick: bool = option(
        False,
        help="Δ in {0,2}, q in {1,2}, 8 episodes a point (small VLA: 4 envs per checkpoint "
        "set; the learned policies on pick_place only unless --tasks is given)",
    )
    json: str | None = None  # also write the JSON here
    out: str = str(DEFAULT_OUT)  # output directory
    checkpoints: tuple[str, ...] | None = option(
        None,
        help="dirs, each with {policy}-{plain,offsets} for the learned policies run (one per "
        "training seed; rows pool them); default: the --train ones when --train, else the "
        "shipped seed0,seed1 (small_vla only)",
    )
    train: bool = False  # record the demos and retrain the learned --policies first
    episodes: int = DEMO_EPISODES  # --train: demos per task
    steps: int | None = None  # --train: override the configs' steps
    encoder_steps: int | None = option(
        None,
        help="--train: image-encoder pre-training steps (small VLA 2,000, SmolVLA's vision "
        "tower 1,000)",
    )
    encoder_envs: int | None = option(
        None, help="--train: envs per expert rollout for the encoder's frames (32)"
    )
    train_seeds: tuple[int, ...] = TRAIN_SEEDS  # --train: training seeds, one checkpoint set each
    tasks: tuple[str, ...] | None = option(None, help=f"of {','.join(TASKS)} (default: all)")
    policies: tuple[str, ...] = option(
        DEFAULT_POLICIES,
        help=f"of {','.join(POLICIES)} (smolvla: no shipped checkpoints; --train or --checkpoints)",
    )
    methods: tuple[str, ...] = option(tuple(METHODS), help=f"of {','.join(METHODS)}")
    delays: tuple[int, ...] | None = None  # inference delays Δ (default 0,1,2,3; --quick 0,2)
    q: tuple[float, ...] | None = None  # quantization factors (default 1,1.5,2,3; --quick 1,2)
    n: int | None = None  # envs per task and point
    seed: int = 1000  # env seed of every point (the same for every method)
    plot_delay: int = 2  # Δ of the plots (else the largest run)
    episode_steps: int | None = None  # ticks per episode (200)
    min_k: int = option(
        EXECUTION_HORIZON, help="K = max(delay, min_k) macro-actions per chunk (1: K = max(Δ, 1))"
    )


PROG = "vlash bench manipulation"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["merge"]:
        return merge_main(argv[1:])
    a = parse(ManipulationBenchConfig, argv, prog=PROG)
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    policies = a.policies
    for x in policies:
        if x not in POLICIES:
            raise usage_error(PROG, f"unknown policy {x!r}; valid: {list(POLICIES)}")
    learned = tuple(x for x in policies if x in LEARNED)
    training = None
    train_seeds = a.train_seeds
    out = Path(a.out)
    if a.train:
        enc = [] if a.encoder_steps is None else ["--steps", str(a.encoder_steps)]
        enc += [] if a.encoder_envs is None else ["--envs", str(a.encoder_envs)]
        vision = [] if a.encoder_steps is None else ["--vision_steps", str(a.encoder_steps)]
        vision += [] if a.encoder_envs is None else ["--envs", str(a.encoder_envs)]
        training = train(out, a.episodes, a.steps, train_seeds, tuple(enc), learned, tuple(vision))
    ckpt: list[Path] = (
        [Path(x) for x in a.checkpoints]
        if a.checkpoints
        else train_sets(out, train_seeds)
        if a.train
        else list(SHIPPED_CHECKPOINT_SETS)
    )
    delays = a.delays if a.delays else ((0, 2) if a.quick else DELAYS)
    qs = a.q if a.q else ((1.0, 2.0) if a.quick else QUANTIZATIONS)
    n: int | dict[str, int] = a.n or 32
    if a.quick and a.n is None:  # 8 episodes a point, split over the checkpoint sets
        n = {"planner": 8, **{x: max(1, 8 // len(ckpt)) for x in LEARNED}}
    tasks: tuple[str, ...] | dict[str, tuple[str, ...]] = a.tasks or TASKS
    if a.quick and a.tasks is None:  # the learned policies on pick_place only
        tasks = {"planner": TASKS, **{x: ("pick_place",) for x in LEARNED}}
    methods = a.methods
    for m in methods:
        if m not in METHODS:
            raise usage_error(PROG, f"unknown method {m!r}; valid: {list(METHODS)}")
    rows = sweep(
        ckpt, tasks, methods, delays, qs, n, seed=a.seed, episode_steps=a.episode_steps,
        policies=policies, min_k=a.min_k,
    )  # fmt: skip
    means = task_mean_rows(rows)
    goals = policy_targets(rows, means, policies)
    out.mkdir(parents=True, exist_ok=True)
    plot_delay = a.plot_delay if a.plot_delay in delays else max(delays)
    pngs = []
    for x in policies:
        png = out / f"manipulation-{x}.png"
        plot([r for r in rows if r["policy"] == x], png, plot_delay, title=x)
        pngs.append(str(png))
    payload = {
        "benchmark": "manipulation",
        "command": shlex.join(["vlash", "bench", "manipulation", *argv]),
        "checkpoints": [str(c) for c in ckpt],
        "grid": {
            "tasks": tasks if isinstance(tasks, dict) else {p: tasks for p in policies},
            "methods": methods,
            "delays": delays,
            "q": qs,
            "n": n,
            "checkpoint_sets": len(ckpt) if learned else 0,
            "horizon": 16,
            "K": f"max(delay, {a.min_k})",
            "fps": 20,
            "seed": a.seed,
        },  # fmt: skip
        "results": rows,
        "task_means": means,
        "targets": goals,
        "training": training,
        "plots": pngs,
        "wall_s": round(time.perf_counter() - t0, 1),
        "machine": machine(),
    }
    write_json(out / "manipulation.json", payload)
    if a.json:
        write_json(a.json, payload)
    cols = ["policy", "task", "method", "delay", "q", "success_rate", "ci95", "completion_s"]
    print(table([*rows, *means], [(c, c) for c in cols]))
    for g in goals:
        verdict = "met" if g["met"] else "MISSED" if g["met"] is False else "n/a"
        print(f"target [{g['policy']}]: {g['target']}: {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
