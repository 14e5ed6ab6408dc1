"""Train the flow-mixer checkpoints that `vlash bench delays` evaluates (a cache).

    python -m vlash.bench.delays_train                      # every task, both variants
    python -m vlash.bench.delays_train --tasks goalie --variants offsets --steps 8000

For each task: roll out the scripted expert (delta actions, zero delay, re-planning every
tick, at disturbance `--disturbance`, default `DISTURBANCE`) for `--episodes` episodes, keep
the successful ones, and train the RTC paper's chunking flow policy (H=8, 4-block MLP-Mixer,
flow matching) in two variants:

    plain    no offset augmentation (the Sync / Naive / RTC / BID baselines and the
             "future state without offsets" ablation)
    offsets  VLASH offset augmentation, d ~ U{0..max_offset} (max_offset = 4)

Each checkpoint is a directory `<out>/<task>-<action kind>-<variant>/` with
model.safetensors + config.json (task, action kind, max_offset, training settings, loss).
An existing checkpoint is reused unless `--force`. One torch thread per process.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from vlash.policies import flow_mixer as fm
from vlash.sim import tasks as _tasks
from vlash.sim.demos import rollout_batch

DEFAULT_OUT = "outputs/delays/checkpoints"
DISTURBANCE = 0.25
"""The suite's disturbance level for the benchmark (task default: 1). Chosen from the scripted
experts (`python -m vlash.sim.delay_sweep --disturbance ...`): at 0.25 the naive expert still
fails at Δ >= 2 while an execution-time-aware expert stays within a few points of sync for
Δ <= 2; at 1 even that expert is 10 points below sync at Δ = 2 and 33 at Δ = 4, so no policy
could meet the benchmark's targets (docs: README, "Success vs delay")."""
VARIANTS = {"plain": 0, "offsets": 4}
"""variant -> max_offset used in training."""
DEFAULT_STEPS = {"plain": 2000, "offsets": 8000}
"""Offset augmentation spreads the data over 5 offsets: it gets more steps."""


def checkpoint_dir(out: str | Path, task: str, variant: str, action_kind: str = "delta") -> Path:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid: {sorted(VARIANTS)}")
    return Path(out) / f"{task}-{action_kind}-{variant}"


def checkpoint_disturbance(meta: dict) -> float:
    """The disturbance a checkpoint's demos were recorded at (1.0 before it was recorded)."""
    return float(meta.get("disturbance", 1.0))


def expert_episodes(
    task_name: str,
    num_episodes: int,
    action_kind: str = "delta",
    seed: int = 0,
    disturbance: float = DISTURBANCE,
) -> list[fm.Episode]:
    """`num_episodes` successful zero-delay expert episodes (batched rollouts)."""
    task = _tasks.make_task(
        task_name, min(num_episodes, 1024), action_kind=action_kind, disturbance=disturbance
    )
    expert = _tasks.make_expert(task)
    out: list[fm.Episode] = []
    batch = 0
    while len(out) < num_episodes:
        for ep in rollout_batch(task, expert, seed=seed + 7919 * batch):
            if ep["success"] and len(out) < num_episodes:
                out.append(
                    fm.Episode(
                        ep["observation.state"], ep["observation.environment_state"], ep["action"]
                    )
                )
        batch += 1
        if batch > 20:
            raise RuntimeError(f"{task_name}: the expert succeeds too rarely to collect demos")
    return out


def train_one(
    task_name: str,
    variant: str,
    out: str | Path = DEFAULT_OUT,
    *,
    episodes: int = 1024,
    steps: int = 8000,
    width: int = 48,
    channel_hidden: int = 128,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    action_kind: str = "delta",
    disturbance: float = DISTURBANCE,
    force: bool = False,
    log_every: int = 500,
    data: list[fm.Episode] | None = None,
) -> Path:
    """Train (or reuse) one checkpoint; returns its directory."""
    path = checkpoint_dir(out, task_name, variant, action_kind)
    if (path / fm.CONFIG_FILE).is_file() and not force:
        cached = checkpoint_disturbance(json.loads((path / fm.CONFIG_FILE).read_text()))
        if cached != disturbance:
            raise ValueError(
                f"{path} was trained at disturbance {cached}, not {disturbance}: "
                "pass --force to retrain it or --out for another cache"
            )
        print(f"{path}: cached", flush=True)
        return path
    torch.set_num_threads(1)
    start = time.perf_counter()
    if data is None:
        data = expert_episodes(task_name, episodes, action_kind, seed, disturbance)
    ep = data[0]
    cfg = fm.FlowMixerConfig(
        state_dim=ep.state.shape[1],
        env_dim=ep.env_state.shape[1],
        action_dim=ep.action.shape[1],
        width=width,
        channel_hidden=channel_hidden,
    )
    space = _tasks.make_task(task_name, 1, action_kind=action_kind).action_space
    policy = fm.make_policy(data, space, cfg, seed=seed)
    max_offset = VARIANTS[variant]
    losses = fm.fit(
        policy,
        data,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        max_offset=max_offset,
        seed=seed,
        log_every=log_every,
    )
    meta = {
        "task": task_name,
        "variant": variant,
        "disturbance": disturbance,
        "max_offset": max_offset,
        "trained_offsets": list(range(max_offset + 1)),
        "train": {
            "episodes": len(data),
            "steps": steps,
            "batch_size": batch_size,
            "lr": lr,
            "seed": seed,
            "final_loss": float(np.mean(losses[-100:])),
            "wall_s": round(time.perf_counter() - start, 1),
        },
    }
    fm.save_checkpoint(policy, path, meta)
    print(
        f"{path}: trained in {meta['train']['wall_s']} s, loss {meta['train']['final_loss']:.4f}",
        flush=True,
    )
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="*", default=sorted(_tasks.TASKS))
    p.add_argument("--variants", nargs="*", default=list(VARIANTS))
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--episodes", type=int, default=1024)
    p.add_argument("--steps", type=int, default=None, help="default: 2000 plain, 8000 offsets")
    p.add_argument("--width", type=int, default=48)
    p.add_argument("--channel-hidden", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--disturbance", type=float, default=DISTURBANCE)
    p.add_argument("--force", action="store_true")
    args = p.parse_args(argv)
    for name in args.tasks:
        _tasks.task_classes(name)  # clear error listing the valid tasks
    for v in args.variants:
        if v not in VARIANTS:
            p.error(f"unknown variant {v!r}; valid: {sorted(VARIANTS)}")
    summary = {}
    for name in args.tasks:
        data = None
        for v in args.variants:
            if not (checkpoint_dir(args.out, name, v) / fm.CONFIG_FILE).is_file() or args.force:
                data = data or expert_episodes(
                    name, args.episodes, seed=args.seed, disturbance=args.disturbance
                )
            try:
                path = train_one(
                    name,
                    v,
                    args.out,
                    episodes=args.episodes,
                    steps=args.steps or DEFAULT_STEPS[v],
                    width=args.width,
                    channel_hidden=args.channel_hidden,
                    seed=args.seed,
                    disturbance=args.disturbance,
                    force=args.force,
                    data=data,
                )
            except ValueError as e:  # a cached checkpoint of another disturbance
                p.error(str(e))
            summary[path.name] = json.loads((path / fm.CONFIG_FILE).read_text())["train"]
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
