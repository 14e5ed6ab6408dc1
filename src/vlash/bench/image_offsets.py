"""Why offset fine-tuning costs the image policies success: the frame vs the offset state.

    python -m vlash.bench.image_offsets --checkpoints=outputs/image_study/seed0,... \\
        [--task=whack_a_mole] [--json=FILE]

Offset training pairs the frame at t with the state s_{t+δ} and the label a_{t+δ : t+δ+H}:
the frame shows the arm where the state says it no longer is, and the world as it was δ
ticks before the label. Which of the two costs the policy? On held-out scripted-expert
episodes (rendered as the image checkpoints see them, `vlash.sim.image_obs`), for each
checkpoint variant (plain, offsets; one set per training seed) and δ, the chunk's error
against the offset label under three inputs, with the same noise:

    stale    frame_t, s_{t+δ}: the offset training pair (VLASH at Δ = δ, exact roll-forward)
    synced   frame_t with the arm redrawn at s_{t+δ} (world and trail still at t), s_{t+δ}
    fresh    frame_{t+δ}, s_{t+δ}: nothing stale (the sync ceiling at this tick)

At δ = 0 the three coincide. stale - synced is what the frame's arm costs; synced - fresh
what the stale world costs. `arm_px` is how far the end effector moved in those δ ticks, in
pixels of the frame. Errors are rms over the chunk's H actions and both joints (radians of
delta command per tick), averaged over the samples, then over training seeds (± the seeds'
95 % half-width, t-based).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlash.cli_args import option, parse, usage_error
from vlash.core import features as _features
from vlash.report import machine, table, write_json
from vlash.sim import image_obs as _image_obs
from vlash.sim import tasks as _tasks
from vlash.sim.arm import end_effector
from vlash.sim.tasks.base import IMAGE_KEY

CONDITIONS = ("stale", "synced", "fresh")
VARIANTS = ("plain", "offsets")
PROG = "python -m vlash.bench.image_offsets"


@dataclass(frozen=True)
class ImageOffsetsConfig:
    """Why offsets cost the image policies success: the frame's arm vs the stale world."""

    checkpoints: tuple[str, ...] = option(
        (),
        help="roots written by vlash.bench.image_train --out, one per training seed (required)",
    )
    task: str = option("whack_a_mole", help=f"of {' '.join(sorted(_tasks.TASKS))}")
    delays: tuple[int, ...] = (0, 1, 2, 3, 4)  # offsets δ measured
    envs: int = 64  # held-out expert episodes (one batch)
    samples_per_env: int = 8  # ticks drawn per episode
    seed: int = 10_000  # the held-out episodes' seed (image_train's demos use 0..)
    disturbance: float = 0.25  # the task's disturbance, as the checkpoints' demos
    json: str | None = None  # write the results here


@dataclass(frozen=True)
class Episodes:
    """One batched expert rollout, replayed: per tick t (axis 1) the state, the expert's
    action, the frame, and the frame with the arm redrawn at the state of t + δ."""

    state: np.ndarray  # [B, T, 2]
    action: np.ndarray  # [B, T, 2]
    frame: np.ndarray  # [B, T, S, S, 3]
    synced: dict[int, np.ndarray]  # δ -> [B, T, S, S, 3] (arm at t + δ; zeros past the end)
    length: np.ndarray  # [B]
    instruction: str
    pixel: float  # world units per pixel


def record(task_name: str, envs: int, delays: tuple[int, ...], seed: int, disturbance: float):
    """Roll the scripted expert out once, then replay its actions on a fresh task with the
    same seed, drawing each tick's frame again with the arm moved to where it is δ ticks
    later (the world, trail included, unchanged); the replay is checked to retrace the
    rollout exactly."""
    config = _image_obs.task_config(task_name)

    def fresh_task():
        return _tasks.make_task(
            task_name, envs, action_kind="delta", disturbance=disturbance, config=config
        )

    task = fresh_task()
    expert = _tasks.make_expert(task)
    task.reset(seed)
    states, actions, frames, alive = [], [], [], []
    while not task.done().all():
        obs = task.get_observation()
        action = expert.infer(obs)[:, 0]
        states.append(obs[_features.STATE])
        frames.append(obs[IMAGE_KEY])
        actions.append(action)
        alive.append(~task.done())
        task.send_action(action)
    state, action = np.stack(states, 1), np.stack(actions, 1)
    frame, length = np.stack(frames, 1), np.stack(alive, 1).sum(1)
    steps = state.shape[1]
    replay = fresh_task()
    replay.reset(seed)
    synced = {d: np.zeros_like(frame) for d in delays if d > 0}
    for t in range(steps):
        obs = replay.get_observation()
        if not np.array_equal(obs[_features.STATE], state[:, t]):
            raise RuntimeError(f"the replay left the recorded rollout at tick {t}")
        q = replay.q.copy()
        for d, out in synced.items():
            if t + d < steps:
                replay.q = state[:, t + d].copy()
                out[:, t] = replay.render()
        replay.q = q
        replay.send_action(action[:, t])
    x0, x1, y0, y1 = config.view
    return Episodes(
        state,
        action,
        frame,
        synced,
        length,
        task.instruction,
        max(x1 - x0, y1 - y0) / config.image_size,
    )


def sample_ticks(length: np.ndarray, need: int, per_env: int, seed: int) -> list[tuple[int, int]]:
    """(env, t) pairs with `need` ticks of episode after t, `per_env` per episode at most."""
    rng = np.random.default_rng(seed)
    out = []
    for b, n in enumerate(length):
        valid = np.arange(max(int(n) - need, 0))
        if len(valid):
            out += [(b, int(t)) for t in rng.choice(valid, min(per_env, len(valid)), replace=False)]
    return out


def inputs(ep: Episodes, ticks, d: int, condition: str) -> dict[str, Any]:
    """The observation batch of one condition at offset d (see the module docstring)."""
    b = np.array([i for i, _ in ticks])
    t = np.array([j for _, j in ticks])
    if condition == "fresh":
        frame = ep.frame[b, t + d]
    elif condition == "synced" and d > 0:
        frame = ep.synced[d][b, t]
    else:
        frame = ep.frame[b, t]
    return {
        _features.STATE: ep.state[b, t + d],
        IMAGE_KEY: frame,
        _features.TASK: [ep.instruction] * len(b),
    }


def label(ep: Episodes, ticks, d: int, horizon: int) -> np.ndarray:
    """The offset label a_{t+d : t+d+H} [N, H, 2]."""
    return np.stack([ep.action[b, t + d : t + d + horizon] for b, t in ticks])


def measure(cfg: ImageOffsetsConfig) -> dict[str, Any]:
    from tqdm import tqdm

    from vlash.bench.delays_train import checkpoint_dir
    from vlash.policies import pretrained

    t0 = time.perf_counter()
    ep = record(cfg.task, cfg.envs, cfg.delays, cfg.seed, cfg.disturbance)
    policies = {
        (i, v): pretrained.load(checkpoint_dir(root, cfg.task, v, observation="image"))
        for i, root in enumerate(cfg.checkpoints)
        for v in VARIANTS
    }
    horizon = next(iter(policies.values()))[1].horizon
    ticks = sample_ticks(ep.length, max(cfg.delays) + horizon, cfg.samples_per_env, cfg.seed)
    b = np.array([i for i, _ in ticks])
    t = np.array([j for _, j in ticks])
    ee = end_effector(_image_obs.task_config(cfg.task).arm, ep.state)  # [B, T, 2]
    arm_px = {
        d: float(np.linalg.norm(ee[b, t + d] - ee[b, t], axis=-1).mean() / ep.pixel)
        for d in cfg.delays
    }
    targets = {d: label(ep, ticks, d, horizon) for d in cfg.delays}  # the same for every policy
    per_seed: list[dict[str, Any]] = []
    bar = tqdm(total=len(policies) * len(cfg.delays), desc="image offsets", unit="pt")
    for (i, v), (policy, _meta) in policies.items():
        for d in cfg.delays:
            target = targets[d]
            scale = float(np.sqrt((target**2).mean()))
            row: dict[str, Any] = {"training_seed_index": i, "variant": v, "delta": d}
            for c in CONDITIONS:
                policy.generator.manual_seed(1000 + d)  # the same noise in every condition
                chunk = np.asarray(policy.infer(inputs(ep, ticks, d, c)))
                row[c] = float(np.sqrt(((chunk - target) ** 2).mean(axis=(1, 2))).mean())
            row["label_rms"] = scale
            per_seed.append(row)
            bar.update()
    bar.close()
    rows = []
    for v in VARIANTS:
        for d in cfg.delays:
            mine = [r for r in per_seed if r["variant"] == v and r["delta"] == d]
            row = {"variant": v, "delta": d, "arm_px": arm_px[d], "n_seeds": len(mine)}
            for c in CONDITIONS:
                vals = np.array([r[c] for r in mine])
                row[c] = float(vals.mean())
                row[f"{c}_ci95"] = _ci95(vals)
            row["arm_cost"] = row["stale"] - row["synced"]
            row["world_cost"] = row["synced"] - row["fresh"]
            row["label_rms"] = float(np.mean([r["label_rms"] for r in mine]))
            rows.append(row)
    return {
        "benchmark": "image_offsets",
        "config": dataclasses.asdict(cfg),
        "samples": len(ticks),
        "horizon": horizon,
        "pixel_world_units": ep.pixel,
        "results": rows,
        "per_seed": per_seed,
        "wall_s": round(time.perf_counter() - t0, 1),
        "machine": machine(),
    }


T_975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306}
"""Student's t 97.5 % quantile by degrees of freedom (few seeds: the normal's 1.96 is wrong)."""


def _ci95(vals: np.ndarray) -> float:
    """The t-based 95 % half-width of the mean over training seeds (nan for one seed)."""
    if len(vals) < 2:
        return float("nan")
    q = T_975.get(len(vals) - 1, 1.96)
    return float(q * vals.std(ddof=1) / np.sqrt(len(vals)))


def main(argv: list[str] | None = None) -> int:
    cfg = parse(ImageOffsetsConfig, argv, prog=PROG)
    if not cfg.checkpoints:
        raise usage_error(PROG, "--checkpoints: at least one image_train output root")
    if any(d < 0 for d in cfg.delays) or cfg.envs < 1 or cfg.samples_per_env < 1:
        raise usage_error(PROG, "delays must be >= 0, --envs and --samples_per_env >= 1")
    try:
        _tasks.task_classes(cfg.task)
        for root in cfg.checkpoints:
            if not Path(root).is_dir():
                raise FileNotFoundError(f"--checkpoints: no directory {root}")
        payload = measure(cfg)
    except (ValueError, FileNotFoundError) as e:
        raise usage_error(PROG, str(e)) from None
    cols = [("variant", "variant"), ("delta", "δ"), ("arm_px", "arm px")]
    cols += [(c, c) for c in CONDITIONS] + [("arm_cost", "arm cost"), ("world_cost", "world cost")]
    print(table(payload["results"], cols))
    print(
        f"{payload['samples']} samples from {cfg.envs} held-out episodes of {cfg.task}, "
        f"{len(cfg.checkpoints)} training seed(s); rms error vs the offset label"
    )
    if cfg.json:
        write_json(cfg.json, payload)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
