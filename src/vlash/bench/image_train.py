"""Train the image-observation checkpoints that `vlash bench delays --observations image` evaluates.

    python -m vlash.bench.image_train --tasks whack_a_mole            # plain + offsets
    python -m vlash.bench.image_train --tasks goalie --variants offsets --steps 4000

The paper's setting in miniature: the small VLA (`vlash.policies.small_vla`: patch
encoder, byte tokenizer, one transformer over [image | text | state + action tokens], flow
matching) reads the world from the rendered frame ``observation.images.top`` (the arm
visible; 32 px with a 3-tick motion trail, `vlash.sim.image_obs`), the joint state and the
instruction, never the symbolic world vector. Demos: the task's scripted expert
(`sim_expert` dataset with ``observation: image``). Variants as `vlash.bench.delays_train`:

    plain    no offsets (sync / naive / RTC / BID and the vlash_no_offsets ablation)
    offsets  VLASH offsets d in 0..4 with a shared observation: the 5 branches of one frame
             packed into one forward (`vlash.core.packing`), the paper's efficient
             fine-tuning (32 frames x 5 branches per step: 1.3x a plain step's CPU)

vlash vs vlash_no_offsets on these checkpoints is the paper's offset claim: a VLA that
sees the arm in the image may ignore its state input, and then a rolled-forward state
cannot help it unless offset training taught it to read the state.

Each checkpoint is a `vlash train` run (`train_config`; the same configs ship as
configs/train/small_vla_sim_<task>_<variant>.yaml) written to
`vlash.bench.delays_train.checkpoint_dir(out, task, variant, observation="image")`; an
existing one is reused unless `--force` (one recorded with other demo settings is an
error). One torch thread. `image_task_config` is the task config to evaluate them on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

from vlash.bench import delays_train as _delays_train
from vlash.cli_args import parse
from vlash.sim import image_obs as _image_obs
from vlash.sim import tasks as _tasks
from vlash.training.config import (
    DatasetConfig,
    OptimizerConfig,
    PolicyConfig,
    SimExpertConfig,
    TrainConfig,
)

VARIANTS = {"plain": 0, "offsets": 4}
"""variant -> max_offset used in training (as `vlash.bench.delays_train.VARIANTS`)."""
Variant = Literal["plain", "offsets"]
"""A name of VARIANTS (the command line's choices)."""
DEFAULT_STEPS = 4000
"""Both variants (the offsets variant trains all 5 offsets of a frame in one step). Measured
on whack-a-mole (one torch thread): plain 1,500 steps = 112 CPU-s, offsets 147 CPU-s, demo
rendering and imports included, so 4,000 steps is about 4.5 / 6 CPU-minutes."""
DEFAULT_EPISODES = 256
"""Expert episodes per task: 32 px frames are 3 kB each (whack-a-mole: 16 k frames)."""
BATCH_FRAMES = {"plain": 32, "offsets": 32}
"""Observations per step: plain 32 single-offset samples; offsets 32 frames x 5 branches.
The image encoder learns from the frames a step sees: with 8 frames x 5 branches (the same
targets per step as plain) whack-a-mole's offsets checkpoint barely read the image (loss
0.54 vs 0.35 at 1,500 steps)."""


def checkpoint_dir(
    out: str | Path,
    task: str,
    variant: str,
    action_kind: str = "delta",
    *,
    suite: str = "kinematic",
) -> Path:
    """Where the image checkpoint lives (`delays_train.checkpoint_dir` for observation image)."""
    return _delays_train.checkpoint_dir(
        out, task, variant, action_kind, suite=suite, observation="image"
    )


def image_task_config(
    task: str, policy_image_size: int = _image_obs.IMAGE_SIZE
) -> _tasks.TaskConfig:
    """The task config an image checkpoint is evaluated on: rendered frames at the policy's
    image size with the motion trail it was trained with (pass it to `make_task(config=)`)."""
    return _image_obs.task_config(task, image_size=policy_image_size)


def train_config(
    task_name: str,
    variant: str,
    out: str | Path = _delays_train.DEFAULT_OUT,
    *,
    episodes: int = DEFAULT_EPISODES,
    steps: int = DEFAULT_STEPS,
    image_size: int = _image_obs.IMAGE_SIZE,
    patch_size: int = 8,
    width: int = 64,
    depth: int = 2,
    image_encoder: str = "conv",
    batch_size: int | None = None,
    lr: float = 1e-3,
    seed: int = 0,
    action_kind: str = "delta",
    disturbance: float = _delays_train.DISTURBANCE,
    suite: _delays_train.Suite = "kinematic",
    action_noise: float = 0.0,
    experts: int = 1,
    log_every: int = 200,
) -> TrainConfig:
    """One image checkpoint's `vlash train` run: AdamW lr 1e-3 (betas 0.9/0.999, weight
    decay 1e-4), grad clip 1, linear warmup over steps // 20 then cosine to 0, as the
    flow-mixer checkpoints; `batch_size` observations per step (default `BATCH_FRAMES`)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid: {sorted(VARIANTS)}")
    return TrainConfig(
        dataset=DatasetConfig(
            kind="sim_expert",
            max_offset=VARIANTS[variant],
            shared_observation=VARIANTS[variant] > 0,
            action_kind=action_kind,  # type: ignore[arg-type]
            sim=SimExpertConfig(
                task=task_name,
                episodes=episodes,
                disturbance=disturbance,
                seed=seed,
                suite=suite,
                action_noise=action_noise,
                experts=experts,
                observation="image",
            ),
        ),
        policy=PolicyConfig(
            type="small_vla",
            horizon=8,
            width=width,
            num_steps=10,
            image_size=image_size,
            patch_size=patch_size,
            max_text_len=16,
            depth=depth,
            heads=4,
            image_encoder=image_encoder,  # type: ignore[arg-type]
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
        output_dir=str(checkpoint_dir(out, task_name, variant, action_kind, suite=suite)),
        steps=steps,
        batch_size=BATCH_FRAMES[variant] if batch_size is None else batch_size,
        seed=seed,
        save_every=steps,
        keep_last_n=1,
        log_every=log_every or steps,
        cpu=True,
        num_threads=1,
        progress=False,
    )


_cached = _delays_train._cached


def train_one(
    task_name: str,
    variant: str,
    out: str | Path = _delays_train.DEFAULT_OUT,
    *,
    force: bool = False,
    **settings,
) -> Path:
    """Train (or reuse) one image checkpoint; returns its output dir. `settings`:
    `train_config`'s."""
    return _delays_train.train_or_reuse(
        train_config(task_name, variant, out, **settings), force=force
    )


PROG = "python -m vlash.bench.image_train"


@dataclass(frozen=True)
class ImageTrainConfig:
    """Train the image-observation checkpoints that `vlash bench delays --observations image` evaluates."""

    tasks: tuple[str, ...] = tuple(sorted(_tasks.TASKS))  # tasks to train
    variants: tuple[Variant, ...] = get_args(Variant)  # checkpoint variants
    out: str = _delays_train.DEFAULT_OUT  # checkpoint root (see checkpoint_dir)
    episodes: int = DEFAULT_EPISODES  # scripted-expert demo episodes per task
    steps: int = DEFAULT_STEPS  # optimizer steps per variant
    image_size: int = _image_obs.IMAGE_SIZE  # rendered frame size (px)
    width: int = 64  # the small VLA's width
    seed: int = 0  # training seed
    disturbance: float = _delays_train.DISTURBANCE  # the demos' disturbance level
    suite: _delays_train.Suite = "kinematic"  # arm model
    action_kind: _delays_train.ActionKind = "delta"  # the demos' (and policy's) actions
    action_noise: float = 0.0  # env action noise in the demos
    force: bool = False  # retrain even where a checkpoint exists


def main(argv: list[str] | None = None) -> int:
    args = parse(ImageTrainConfig, argv, prog=PROG)
    for name in args.tasks:
        _tasks.task_classes(name)  # clear error listing the valid tasks
    summary = _delays_train.train_grid(
        PROG,
        train_one,
        args.tasks,
        args.variants,
        args.out,
        force=args.force,
        label=str,
        episodes=args.episodes,
        steps=args.steps,
        image_size=args.image_size,
        width=args.width,
        seed=args.seed,
        disturbance=args.disturbance,
        suite=args.suite,
        action_kind=args.action_kind,
        action_noise=args.action_noise,
    )
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
