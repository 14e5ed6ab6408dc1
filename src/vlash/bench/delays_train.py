"""Train the flow-mixer checkpoints that `vlash bench delays` evaluates (a cache).

    python -m vlash.bench.delays_train                      # every task, both variants
    python -m vlash.bench.delays_train --tasks goalie --variants offsets --steps 8000
    python -m vlash.bench.delays_train --suite dynamics --action_kind absolute \
        --action_noise 0.1 --experts 4                      # a v2 axis (issue 12)

Each checkpoint is one `vlash.training` run (`train_config` gives its TrainConfig; the same
configs ship as configs/train/flow_mixer_<task>_<variant>.yaml for `vlash train`): the RTC
paper's chunking flow policy (H=8, 4-block MLP-Mixer, flow matching) trained on the
successful episodes of the task's scripted expert (delta actions, zero delay, re-planning
every tick, at disturbance `--disturbance`, default `DISTURBANCE`), in two variants:

    plain    no offset augmentation (the Sync / Naive / RTC / BID baselines and the
             "future state without offsets" ablation)
    offsets  VLASH offset augmentation, d ~ U{0..max_offset} (max_offset = 4)
    rtc_train          training-time RTC (`vlash.core.rtc_train`): state s_t, chunk a_t..,
                       its first d ~ U{0..4} actions clean and unlossed (method rtc_train)
    offsets_rtc_train  both at once: state s_t+d, the same chunk a_t.. with its first d
                       actions clean, d ~ U{0..4} (method vlash_rtc_train)

A2C2 correction heads (`--correctors`, method names of `vlash.runtime.methods` with a head:
a2c2, vlash_a2c2, rtc_train_a2c2) are trained on their method's base checkpoint for its mode
(`vlash.training.a2c2`, the base frozen) into `corrector_dir`: `<checkpoint dir>-a2c2-<mode>`.

Each checkpoint is a training output dir `<out>/<task>-<action kind>-<variant>/` for the
kinematic suite on symbolic observations (the shipped layout), `<out>/<suite>/...` for
another suite, `<out>/<suite>-image/...` for image observations (`checkpoint_dir`);
`vlash.policies.pretrained` layout (`pretrained.load` follows its checkpoints/last), saved
once, at the end. The demos' suite, action kind, action noise and number of experts are
recorded in the checkpoint (SimTaskMeta). An existing checkpoint is reused unless `--force`
(one recorded with other demo settings is an error). One torch thread per process.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal, get_args

from vlash.cli_args import option, parse, usage_error
from vlash.policies import pretrained as _pretrained
from vlash.sim import tasks as _tasks
from vlash.training import trainer as _trainer
from vlash.training.config import (
    DatasetConfig,
    OptimizerConfig,
    PolicyConfig,
    RTCTrainConfig,
    SimExpertConfig,
    TrainConfig,
)

DEFAULT_OUT = "outputs/delays/checkpoints"
DISTURBANCE = 0.25
"""The suite's disturbance level for the benchmark (task default: 1). Chosen from the scripted
experts (`python -m vlash.sim.delay_sweep --disturbance ...`): at 0.25 the naive expert still
fails at Δ >= 2 while an execution-time-aware expert stays within a few points of sync for
Δ <= 2; at 1 even that expert is 10 points below sync at Δ = 2 and 33 at Δ = 4, so no policy
could meet the benchmark's targets (docs/benchmarks/delays.md)."""
VARIANTS = {"plain": 0, "offsets": 4, "rtc_train": 0, "offsets_rtc_train": 4}
"""variant -> max_offset used in training."""
RTC_TRAIN_DELAY = {"rtc_train": 4, "offsets_rtc_train": 4}
"""variant -> rtc_train.max_delay (absent: 0, off); offsets_rtc_train's state offset is the
prefix length (rtc_train.state_offset_from_prefix)."""
DEFAULT_STEPS = dict.fromkeys(VARIANTS, 4000)
"""Every variant trains for the same steps: a comparison between methods is only fair when
no checkpoint had more optimization (the shipped kinematic checkpoints predate this and say
so: plain 2,000, offsets 8,000 steps)."""
SHIPPED_STEPS = {"plain": 2000, "offsets": 8000}
"""The steps of the shipped kinematic checkpoints (`src/vlash/assets/goalie-delta-*`,
`assets/delays`), trained before budgets were equalized: `--variants plain --steps 2000`
and `--variants offsets --steps 8000` reproduce them."""
CORRECTOR_STEPS = 3000
"""A2C2 head steps, reported on top of its base checkpoint's."""

Suite = Literal["kinematic", "dynamics"]
ActionKind = Literal["delta", "absolute"]
ObservationKind = Literal["symbolic", "image"]
SUITES: tuple[Suite, ...] = get_args(Suite)
ACTION_KINDS: tuple[ActionKind, ...] = get_args(ActionKind)
OBSERVATIONS: tuple[ObservationKind, ...] = get_args(ObservationKind)


def checkpoint_dir(
    out: str | Path,
    task: str,
    variant: str,
    action_kind: str = "delta",
    *,
    suite: str = "kinematic",
    observation: str = "symbolic",
) -> Path:
    """`<out>/[<suite>[-image]/]<task>-<action kind>-<variant>`: the kinematic suite on
    symbolic observations stays at the top (where the shipped checkpoints are)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid: {sorted(VARIANTS)}")
    for name, value, valid in (
        ("suite", suite, SUITES),
        ("action kind", action_kind, ACTION_KINDS),
        ("observation", observation, OBSERVATIONS),
    ):
        if value not in valid:
            raise ValueError(f"unknown {name} {value!r}; valid: {list(valid)}")
    root = Path(out)
    if (suite, observation) != ("kinematic", "symbolic"):
        root = root / (suite if observation == "symbolic" else f"{suite}-image")
    return root / f"{task}-{action_kind}-{variant}"


def corrector_dir(checkpoint: str | Path, mode: str) -> Path:
    """Where the A2C2 head for `mode` on the base `checkpoint` (a `checkpoint_dir`) lives."""
    c = Path(checkpoint)
    return c.parent / f"{c.name}-a2c2-{mode}"


def train_corrector(
    task_name: str,
    method_name: str,
    out: str | Path = DEFAULT_OUT,
    *,
    force: bool = False,
    steps: int = CORRECTOR_STEPS,
    seed: int = 0,
    action_kind: str = "delta",
    suite: Suite = "kinematic",
    episodes: int = 1024,
    max_delay: int = 4,
    anchors: int = 16384,
) -> Path:
    """Train (or reuse) the A2C2 head of method `method_name` (its base checkpoint must
    exist) on `task_name`; returns its directory."""
    from vlash.policies import a2c2 as _a2c2
    from vlash.runtime import methods as _methods
    from vlash.training import a2c2 as _a2c2_train

    m = _methods.METHODS.get(method_name)
    if m is None or not m.corrector:
        valid = [n for n, x in _methods.METHODS.items() if x.corrector]
        raise ValueError(f"{method_name!r} has no A2C2 head; valid: {valid}")
    base = checkpoint_dir(out, task_name, m.variant, action_kind, suite=suite)
    if not _pretrained.is_checkpoint(base):
        raise ValueError(
            f"{method_name} needs its base checkpoint {base}: train --variants {m.variant}"
        )
    path = corrector_dir(base, m.mode)
    if force and path.exists():
        shutil.rmtree(path)
    if _a2c2.is_corrector(path):
        print(f"{path}: cached", flush=True)
        return path
    _a2c2_train.train(
        _a2c2_train.A2C2TrainConfig(
            base_path=str(base),
            mode=m.mode,  # type: ignore[arg-type]
            max_delay=max_delay,
            output_dir=str(path),
            episodes=episodes,
            anchors=anchors,
            steps=steps,
            seed=seed,
            progress=False,
        )
    )
    return path


def checkpoint_disturbance(meta: _pretrained.PolicyMeta) -> float:
    """The disturbance a checkpoint's demos were recorded at."""
    if meta.sim_task is None:
        raise ValueError("the checkpoint was not trained on a vlash.sim task")
    return meta.sim_task.disturbance


def checkpoint_demos(meta: _pretrained.PolicyMeta) -> dict[str, object]:
    """The demo settings a checkpoint was trained on that the sweep must match:
    disturbance, suite, action_noise, observation (checkpoints written before a field
    existed read its default)."""
    if meta.sim_task is None:
        raise ValueError("the checkpoint was not trained on a vlash.sim task")
    t = meta.sim_task
    return {
        "disturbance": t.disturbance,
        "suite": t.suite,
        "action_noise": t.action_noise,
        "observation": t.observation,
    }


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
    suite: Suite = "kinematic",
    action_noise: float = 0.0,
    experts: int = 1,
    horizon: int = 8,
    max_offset: int = 4,
    log_every: int = 500,
) -> TrainConfig:
    """One checkpoint's training run. The old in-policy `fit` loop as config: AdamW lr 1e-3
    (betas 0.9/0.999, weight decay 1e-4), grad clip 1.0, linear warmup over steps // 20 then
    cosine to 0, batch 256, single-offset samples with d ~ U{0..max_offset}. `horizon` is the
    chunk H; `max_offset` the offsets' d_max and training-time RTC's prefix bound (the
    variants that use one)."""
    steps = DEFAULT_STEPS[variant] if steps is None else steps
    if not 0 <= max_offset < horizon:
        raise ValueError(f"max_offset must be in [0, horizon), got {max_offset} at H={horizon}")
    return TrainConfig(
        dataset=DatasetConfig(
            kind="sim_expert",
            max_offset=max_offset if VARIANTS[variant] else 0,
            shared_observation=False,
            action_kind=action_kind,  # type: ignore[arg-type]
            sim=SimExpertConfig(
                task=task_name,
                episodes=episodes,
                disturbance=disturbance,
                seed=seed,
                suite=suite,
                action_noise=action_noise,
                experts=experts,
            ),
        ),
        policy=PolicyConfig(
            type="flow_mixer",
            horizon=horizon,
            width=width,
            channel_hidden=channel_hidden,
            num_steps=5,
        ),
        rtc_train=RTCTrainConfig(
            max_delay=max_offset if variant in RTC_TRAIN_DELAY else 0,
            state_offset_from_prefix=variant == "offsets_rtc_train",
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
        batch_size=batch_size,
        seed=seed,
        save_every=steps,
        keep_last_n=1,
        log_every=log_every or steps,
        cpu=True,
        num_threads=1,
        progress=False,
    )


def _cached(path: Path, sim: SimExpertConfig, horizon: int | None = None) -> bool:
    """True when `path` holds a checkpoint; one recorded with other demo settings
    (disturbance, suite, action noise, experts, observation) or another chunk size is a
    ValueError."""
    if not _pretrained.is_checkpoint(path):
        return False
    meta = _pretrained.read_meta(path)
    if horizon is not None and meta.horizon != horizon:
        raise ValueError(
            f"{path} has chunk H={meta.horizon}, not {horizon}: "
            "pass --force to retrain it or --out for another cache"
        )
    cached = checkpoint_disturbance(meta)
    if cached != sim.disturbance:
        raise ValueError(
            f"{path} was trained at disturbance {cached}, not {sim.disturbance}: "
            "pass --force to retrain it or --out for another cache"
        )
    assert meta.sim_task is not None
    have = checkpoint_demos(meta) | {"experts": meta.sim_task.experts}
    want = {
        "disturbance": sim.disturbance,
        "suite": sim.suite,
        "action_noise": sim.action_noise,
        "observation": sim.observation,
        "experts": sim.experts,
    }
    if have != want:
        raise ValueError(
            f"{path} was trained on demos {have}, not {want}: "
            "pass --force to retrain it or --out for another cache"
        )
    return True


def train_or_reuse(cfg: TrainConfig, *, force: bool = False) -> Path:
    """Run `cfg` unless its output dir already holds a checkpoint of the same demos (one of
    other demos is a ValueError); `force` retrains. Returns the output dir. Shared by the
    symbolic checkpoints (`train_one`) and the image ones (`vlash.bench.image_train`)."""
    path = Path(cfg.output_dir)
    if force and path.exists():
        shutil.rmtree(path)
    if _cached(path, cfg.dataset.sim, cfg.policy.horizon):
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


def train_one(
    task_name: str,
    variant: str,
    out: str | Path = DEFAULT_OUT,
    *,
    force: bool = False,
    **settings,
) -> Path:
    """Train (or reuse) one checkpoint; returns its output dir. `settings`: `train_config`'s."""
    return train_or_reuse(train_config(task_name, variant, out, **settings), force=force)


def train_grid(
    prog: str,
    train: Callable[..., Path],
    tasks: Sequence[str],
    variants: Sequence[str],
    out: str | Path,
    *,
    force: bool,
    label: Callable[[Path], str],
    **settings: Any,
) -> dict[str, Any]:
    """The training CLIs' loop (this one and `vlash.bench.image_train`): `train(task, variant,
    out, force=, **settings)` for every task x variant; a cached checkpoint of other demos is
    a usage error of `prog` (exit status 2). Returns each checkpoint's training record keyed
    by `label(path)`."""
    summary: dict[str, Any] = {}
    for name in tasks:
        for v in variants:
            try:
                path = train(name, v, out, force=force, **settings)
            except ValueError as e:  # a cached checkpoint of other demo settings
                raise usage_error(prog, str(e)) from None
            training = _pretrained.read_meta(path).training
            summary[label(path)] = dataclasses.asdict(training) if training else None
    return summary


PROG = "python -m vlash.bench.delays_train"


@dataclasses.dataclass(frozen=True)
class DelaysTrainConfig:
    """Train the flow-mixer checkpoints that `vlash bench delays` evaluates (a cache)."""

    tasks: tuple[str, ...] = tuple(sorted(_tasks.TASKS))  # tasks to train
    variants: tuple[str, ...] = option(
        tuple(VARIANTS), help=f"checkpoint variants; valid: {' '.join(VARIANTS)}"
    )
    out: str = DEFAULT_OUT  # checkpoint root (see checkpoint_dir)
    episodes: int = 1024  # scripted-expert demo episodes per task
    steps: int | None = option(
        None, help=f"every variant's steps (default {DEFAULT_STEPS['plain']})"
    )
    # A2C2 heads to train after the checkpoints: a2c2 vlash_a2c2 rtc_train_a2c2 (each needs
    # its base variant)
    correctors: tuple[str, ...] = ()
    corrector_steps: int = CORRECTOR_STEPS  # optimizer steps per A2C2 head
    corrector_anchors: int = 16384  # chunk starts sampled per head
    width: int = 48  # the mixer's width
    channel_hidden: int = 128  # the mixer's channel-MLP hidden size
    batch_size: int = 256  # samples per optimizer step
    seed: int = 0  # training seed
    disturbance: float = DISTURBANCE  # the demos' disturbance level
    suite: Suite = "kinematic"  # arm model
    action_kind: ActionKind = "delta"  # the demos' (and policy's) actions
    action_noise: float = 0.0  # env action noise in the demos (PI's Kinetix protocol: 0.1)
    experts: int = 1  # scripted-expert variants mixed
    horizon: int = 8  # chunk size H
    # d_max: the offsets' bound, training-time RTC's prefix bound and the A2C2 heads'
    # simulated delays
    max_offset: int = 4
    force: bool = False  # retrain even where a checkpoint exists


def main(argv: list[str] | None = None) -> int:
    args = parse(DelaysTrainConfig, argv, prog=PROG)
    for name in args.tasks:
        _tasks.task_classes(name)  # clear error listing the valid tasks
    for v in args.variants:
        if v not in VARIANTS:
            raise usage_error(PROG, f"unknown variant {v!r}; valid: {sorted(VARIANTS)}")
    if args.action_noise < 0 or args.experts < 1:
        raise usage_error(PROG, "--action_noise must be >= 0 and --experts >= 1")
    if not 0 <= args.max_offset < args.horizon:
        raise usage_error(PROG, f"--max_offset must be in [0, --horizon), got {args.max_offset}")
    summary = train_grid(
        PROG,
        train_one,
        args.tasks,
        args.variants,
        args.out,
        force=args.force,
        label=lambda path: path.name,
        episodes=args.episodes,
        steps=args.steps,
        width=args.width,
        channel_hidden=args.channel_hidden,
        batch_size=args.batch_size,
        seed=args.seed,
        disturbance=args.disturbance,
        action_kind=args.action_kind,
        suite=args.suite,
        action_noise=args.action_noise,
        experts=args.experts,
        horizon=args.horizon,
        max_offset=args.max_offset,
    )
    for name in args.tasks:
        for c in args.correctors:
            try:
                path = train_corrector(
                    name,
                    c,
                    args.out,
                    force=args.force,
                    steps=args.corrector_steps,
                    seed=args.seed,
                    action_kind=args.action_kind,
                    suite=args.suite,
                    episodes=args.episodes,
                    anchors=args.corrector_anchors,
                    max_delay=args.max_offset,
                )
            except ValueError as e:
                raise usage_error(PROG, str(e)) from None
            summary[path.name] = _a2c2_meta(path)
    print(json.dumps(summary, indent=2))
    return 0


def _a2c2_meta(path: Path) -> dict[str, Any]:
    from vlash.policies import a2c2 as _a2c2

    return _a2c2.read_meta(path).training


if __name__ == "__main__":
    raise SystemExit(main())
