"""Train the flow-mixer checkpoints that `vlash bench delays` evaluates (a cache).

    python -m vlash.bench.delays_train                      # every task, both variants
    python -m vlash.bench.delays_train --tasks goalie --variants offsets --steps 8000

Each checkpoint is one `vlash.training` run (`train_config` gives its TrainConfig; the same
configs ship as configs/train/flow_mixer_<task>_<variant>.yaml for `vlash train`): the RTC
paper's chunking flow policy (H=8, 4-block MLP-Mixer, flow matching) trained on the
successful episodes of the task's scripted expert (delta actions, zero delay, re-planning
every tick, at disturbance `--disturbance`, default `DISTURBANCE`), in two variants:

    plain    no offset augmentation (the Sync / Naive / RTC / BID baselines and the
             "future state without offsets" ablation)
    offsets  VLASH offset augmentation, d ~ U{0..max_offset} (max_offset = 4)

Each checkpoint is a training output dir `<out>/<task>-<action kind>-<variant>/`
(`vlash.policies.pretrained` layout; `pretrained.load` follows its checkpoints/last), saved
once, at the end. An existing checkpoint is reused unless `--force` (one at another
disturbance is an error). One torch thread per process.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from pathlib import Path

from vlash.policies import pretrained as _pretrained
from vlash.sim import tasks as _tasks
from vlash.training import trainer as _trainer
from vlash.training.config import (
    DatasetConfig,
    OptimizerConfig,
    PolicyConfig,
    SimExpertConfig,
    TrainConfig,
)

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


def checkpoint_disturbance(meta: _pretrained.PolicyMeta) -> float:
    """The disturbance a checkpoint's demos were recorded at."""
    if meta.sim_task is None:
        raise ValueError("the checkpoint was not trained on a vlash.sim task")
    return meta.sim_task.disturbance


def train_config(
    task_name: str,
    variant: str,
    out: str | Path = DEFAULT_OUT,
    *,
    episodes: int = 1024,
    steps: int | None = None,
    width: int = 48,
    channel_hidden: int = 128,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    action_kind: str = "delta",
    disturbance: float = DISTURBANCE,
    log_every: int = 500,
) -> TrainConfig:
    """One checkpoint's training run. The old in-policy `fit` loop as config: AdamW lr 1e-3
    (betas 0.9/0.999, weight decay 1e-4), grad clip 1.0, linear warmup over steps // 20 then
    cosine to 0, batch 256, single-offset samples with d ~ U{0..max_offset}."""
    steps = DEFAULT_STEPS[variant] if steps is None else steps
    return TrainConfig(
        dataset=DatasetConfig(
            kind="sim_expert",
            max_offset=VARIANTS[variant],
            shared_observation=False,
            action_kind=action_kind,  # type: ignore[arg-type]
            sim=SimExpertConfig(
                task=task_name, episodes=episodes, disturbance=disturbance, seed=seed
            ),
        ),
        policy=PolicyConfig(
            type="flow_mixer", horizon=8, width=width, channel_hidden=channel_hidden, num_steps=5
        ),
        optimizer=OptimizerConfig(
            lr=lr,
            betas=(0.9, 0.999),
            weight_decay=1e-4,
            grad_clip_norm=1.0,
            warmup_steps=max(1, steps // 20),
            decay_steps=steps,
            decay_lr=0.0,
        ),
        output_dir=str(checkpoint_dir(out, task_name, variant, action_kind)),
        steps=steps,
        batch_size=batch_size,
        seed=seed,
        save_every=steps,
        keep_last_n=1,
        log_every=log_every or steps,
        cpu=True,
        num_threads=1,
        progress=False,
    )


def _cached(path: Path, disturbance: float) -> bool:
    """True when `path` holds a checkpoint; one at another disturbance is a ValueError."""
    if not _pretrained.is_checkpoint(path):
        return False
    cached = checkpoint_disturbance(_pretrained.read_meta(path))
    if cached != disturbance:
        raise ValueError(
            f"{path} was trained at disturbance {cached}, not {disturbance}: "
            "pass --force to retrain it or --out for another cache"
        )
    return True


def train_one(
    task_name: str,
    variant: str,
    out: str | Path = DEFAULT_OUT,
    *,
    force: bool = False,
    **settings,
) -> Path:
    """Train (or reuse) one checkpoint; returns its output dir. `settings`: `train_config`'s."""
    cfg = train_config(task_name, variant, out, **settings)
    path = Path(cfg.output_dir)
    if force and path.exists():
        shutil.rmtree(path)
    if _cached(path, cfg.dataset.sim.disturbance):
        print(f"{path}: cached", flush=True)
        return path
    _trainer.train(cfg)
    meta = _pretrained.read_meta(path)
    assert meta.training is not None
    print(
        f"{path}: trained in {meta.training.wall_s} s, loss {meta.training.final_loss:.4f}",
        flush=True,
    )
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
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
        for v in args.variants:
            try:
                path = train_one(
                    name,
                    v,
                    args.out,
                    episodes=args.episodes,
                    steps=args.steps,
                    width=args.width,
                    channel_hidden=args.channel_hidden,
                    seed=args.seed,
                    disturbance=args.disturbance,
                    force=args.force,
                )
            except ValueError as e:  # a cached checkpoint of another disturbance
                p.error(str(e))
            training = _pretrained.read_meta(path).training
            summary[path.name] = dataclasses.asdict(training) if training else None
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
