"""The one training loop of vlash, for every policy type (small_vla, flow_mixer, pi0, pi05,
smolvla): offset dataset -> trainable module -> AdamW + cosine schedule, with gradient
accumulation (no_sync between micro-steps), accelerate for multiple processes, checkpoints
in the `vlash.policies.pretrained` layout that resume exactly (same batches, offsets, noise
and flow times), metrics in `metrics.jsonl`, and a progress bar.

Batches are read whole (`OffsetDataset.batch`: one fancy index per column for in-memory
sources), so a small state-based policy trains at the speed of its own forward/backward.
"""

from __future__ import annotations

import functools
import json
import os
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import draccus
import numpy as np
import torch
from tqdm import tqdm

from vlash.core.action_space import ActionSpace
from vlash.data import offsets as _offsets
from vlash.data import synthetic as _synthetic
from vlash.policies import pretrained as _pretrained
from vlash.training import checkpoint as _ckpt
from vlash.training import modules as _modules
from vlash.training import schedule as _schedule
from vlash.training.config import TrainConfig

METRICS_FILE = "metrics.jsonl"
LOSS_WINDOW = 100
"""The checkpoint's final_loss: mean of the last (up to) this many steps' losses."""


def build_dataset(cfg: TrainConfig) -> _offsets.OffsetDataset:
    d = cfg.dataset
    if d.kind == "synthetic":
        source: _offsets.FrameSource = _offsets.TrajectorySource(
            _synthetic.reaching_trajectories(
                d.synthetic_episodes, d.synthetic_length, cfg.policy.image_size, cfg.seed
            )
        )
    elif d.kind == "lerobot":
        if not d.repo_id:
            raise ValueError("dataset.repo_id is required for dataset.kind=lerobot")
        source = _offsets.LeRobotSource.from_repo(d.repo_id, root=d.root)
    elif d.kind == "sim_expert":
        from vlash.sim import demos as _demos

        source = _offsets.TrajectorySource(
            _demos.expert_trajectories(
                d.sim.task,
                d.sim.episodes,
                d.action_kind,
                d.sim.seed,
                d.sim.disturbance,
                suite=d.sim.suite,
                action_noise=d.sim.action_noise,
                experts=d.sim.experts,
                observation=d.sim.observation,
                image_size=cfg.policy.image_size,
            )
        )
    else:
        raise ValueError(
            f"unknown dataset kind {d.kind!r}; valid: ['lerobot', 'sim_expert', 'synthetic']"
        )
    r = cfg.rtc_train
    space = action_space_for(cfg, source.state.shape[1], source.action.shape[1])
    ocfg = _offsets.OffsetConfig(
        max_offset=d.max_offset,
        horizon=cfg.policy.horizon,
        shared_observation=d.shared_observation,
        state_from=d.state_from,
        state_source=space.state_source,
        max_prefix=r.max_delay,
        prefix_distribution=r.distribution,
        prefix_decay=r.decay,
        state_offset_from_prefix=r.state_offset_from_prefix,
    )
    return _offsets.OffsetDataset(source, ocfg, seed=cfg.seed)


def action_space(cfg: TrainConfig, dataset: _offsets.OffsetDataset) -> ActionSpace:
    """What the actions mean (saved in the checkpoint): a sim task's own action space, else
    dataset.action_kind on every dimension with the identity state <- action map."""
    return action_space_for(cfg, dataset.source.state.shape[1], dataset.source.action.shape[1])


def action_space_for(cfg: TrainConfig, state_dim: int, action_dim: int) -> ActionSpace:
    """`action_space` from the dataset's state and action dims; the offset dataset reads its
    state <- action map (state_from="action") from it."""
    if cfg.dataset.kind == "sim_expert":
        from vlash.sim import tasks as _tasks

        sim = cfg.dataset.sim
        return _tasks.make_task(
            sim.task, 1, action_kind=cfg.dataset.action_kind, suite=sim.suite
        ).action_space
    d = cfg.dataset
    if not d.action_kinds:
        space = ActionSpace.uniform(d.action_kind, action_dim, state_dim=state_dim)
    else:
        if len(d.action_kinds) != action_dim:
            raise ValueError(
                f"dataset.action_kinds has {len(d.action_kinds)} entries, the dataset's "
                f"actions have {action_dim} dims"
            )
        kinds = tuple(d.action_kinds)
        source = tuple(
            i if i < action_dim and kinds[i] != "effort" else None for i in range(state_dim)
        )
        space = ActionSpace(kinds=kinds, state_dim=state_dim, state_source=source)  # type: ignore[arg-type]
    if d.state_source:
        space = ActionSpace(
            kinds=space.kinds,
            state_dim=state_dim,
            state_source=tuple(None if j < 0 else j for j in d.state_source),
        )
    hold = [None if np.isnan(v) else float(v) for v in d.action_hold] if d.action_hold else None
    return space.with_units(
        scale=d.action_scale or None,
        low=d.action_low or None,
        high=d.action_high or None,
        hold=hold,
        gain=d.action_gain or None,
    )


def _dataset_meta(
    cfg: TrainConfig, dataset: _offsets.OffsetDataset, given: bool
) -> _pretrained.DatasetMeta:
    d = cfg.dataset
    starts, ends = dataset.source.episode_bounds
    kind: _pretrained.DatasetKind
    if given:
        kind, text = "in_memory", "an OffsetDataset given to trainer.train"
    elif d.kind == "lerobot":
        kind, text = "lerobot", f"LeRobotDataset {d.repo_id}" + (f" at {d.root}" if d.root else "")
    elif d.kind == "sim_expert":
        kind = "sim_expert"
        text = (
            f"vlash.sim scripted expert on {d.sim.task} ({d.action_kind} actions, disturbance "
            f"{d.sim.disturbance}, seed {d.sim.seed}; successful episodes only)"
        )
    else:
        kind, text = "synthetic", f"vlash.data.synthetic reaching (seed {cfg.seed})"
    return _pretrained.DatasetMeta(kind, text, len(starts), int(ends[-1]))


def policy_meta(
    cfg: TrainConfig,
    dataset: _offsets.OffsetDataset,
    space: ActionSpace,
    *,
    steps: int,
    recent_losses: list[float],
    wall_s: float,
    given_dataset: bool = False,
) -> _pretrained.PolicyMeta:
    """The checkpoint's vlash.json at `steps`."""
    d = cfg.dataset
    sim = (
        _pretrained.SimTaskMeta(
            d.sim.task,
            d.action_kind,
            d.sim.disturbance,
            suite=d.sim.suite,
            action_noise=d.sim.action_noise,
            experts=d.sim.experts,
            observation=d.sim.observation,
        )
        if d.kind == "sim_expert" and not given_dataset
        else None
    )
    return _pretrained.PolicyMeta(
        policy_type=cfg.policy.type,
        horizon=cfg.policy.horizon,
        action_space=space,
        trained_offsets=tuple(range(dataset.config.max_offset + 1)),
        dataset=_dataset_meta(cfg, dataset, given_dataset),
        training=_pretrained.TrainingMeta(
            steps=steps,
            batch_size=cfg.batch_size * cfg.grad_accum,
            lr=cfg.optimizer.lr,
            seed=cfg.seed,
            final_loss=float(np.mean(recent_losses)) if recent_losses else float("nan"),
            wall_s=round(wall_s, 1),
        ),
        sim_task=sim,
        rtc_train=(
            _pretrained.RTCTrainMeta(
                max_delay=dataset.config.max_prefix,
                distribution=dataset.config.prefix_distribution,
                decay=dataset.config.prefix_decay,
                state_offset_from_prefix=dataset.config.state_offset_from_prefix,
            )
            if dataset.config.max_prefix > 0
            else None
        ),
    )


class ShardedBatches(torch.utils.data.Dataset):
    """Item k = this process's share of global micro-batch k. Epoch e shuffles with seed (seed, e)
    and drops the last incomplete batch, so a resumed run reads exactly the batches it would
    have read (and, through `set_epoch`, draws the same offsets)."""

    def __init__(
        self, dataset: _offsets.OffsetDataset, batch_size: int, rank: int, world: int, seed: int
    ):
        self.dataset, self.batch_size, self.rank, self.world, self.seed = (
            dataset,
            batch_size,
            rank,
            world,
            seed,
        )
        self.per_epoch = len(dataset) // (batch_size * world)
        if self.per_epoch == 0:
            raise ValueError(
                f"dataset of {len(dataset)} samples is smaller than one global batch ({batch_size * world})"
            )

    def __len__(self) -> int:
        return 1 << 40

    def indices(self, k: int) -> np.ndarray:
        epoch, j = divmod(k, self.per_epoch)
        perm = np.random.default_rng((self.seed, epoch)).permutation(len(self.dataset))
        g = perm[j * self.batch_size * self.world : (j + 1) * self.batch_size * self.world]
        return g[self.rank * self.batch_size : (self.rank + 1) * self.batch_size]

    def __getitem__(self, k: int) -> dict[str, Any]:
        self.dataset.set_epoch(k // self.per_epoch)
        return self.dataset.batch(self.indices(k))


def _batches(sharded: ShardedBatches, start: int, num_workers: int) -> Iterator[dict[str, Any]]:
    sub = torch.utils.data.Subset(sharded, range(start, start + (1 << 30)))
    loader = torch.utils.data.DataLoader(sub, batch_size=None, num_workers=num_workers)
    yield from loader


def _noise_seed(seed: int, step: int, micro: int, rank: int) -> int:
    return int(
        np.random.SeedSequence((seed, step, micro, rank)).generate_state(1, dtype=np.uint64)[0] >> 1
    )


def _trim_metrics(path: Path, last_step: int) -> None:
    """Keep the records up to the resumed step; a line cut short by kill -9 is dropped."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= last_step:
                keep.append(line)
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
    path.write_text("".join(ln + "\n" for ln in keep))


@dataclass(frozen=True)
class TrainResult:
    start_step: int
    step: int
    losses: list[float]
    output_dir: Path
    module: torch.nn.Module
    world_size: int


def train(cfg: TrainConfig, dataset: _offsets.OffsetDataset | None = None) -> TrainResult:
    """Train (or resume, from checkpoints/last) the policy of `cfg`. `dataset`: an offset
    dataset to use instead of cfg.dataset (programmatic use; resuming needs the same one).
    cfg.num_threads holds for the run; torch's thread count is restored after it."""
    threads = torch.get_num_threads()
    if cfg.num_threads is not None:
        torch.set_num_threads(cfg.num_threads)
    try:
        return _train(cfg, dataset)
    finally:
        torch.set_num_threads(threads)


def launched_world_size() -> int:
    """The number of processes the launcher (torchrun, accelerate launch, a cluster's
    wrapper) says this run has; 1 when started as a plain process."""
    return int(os.environ.get("WORLD_SIZE", "1") or 1)


def make_accelerator(cfg: TrainConfig) -> Any:
    """The `Accelerator` of a run, on the backend the machine has: nccl on CUDA, gloo for a
    multi-process launch on a machine without it (accelerate left alone would treat each
    CPU rank as a run of its own, and they would race on the checkpoint). Refuses to start when the processes a
    launcher started did not form one group."""
    from accelerate import Accelerator

    launched = launched_world_size()
    # one process keeps accelerate's own device choice (MPS, XPU, ...)
    cpu = cfg.cpu or (launched > 1 and not torch.cuda.is_available())
    acc = Accelerator(cpu=cpu, gradient_accumulation_steps=cfg.grad_accum)
    if acc.num_processes != launched:
        raise RuntimeError(
            f"the launcher started {launched} processes but they formed a group of "
            f"{acc.num_processes} (accelerate: {acc.distributed_type}); refusing to train "
            "as independent runs that would overwrite each other's checkpoints"
        )
    return acc


def _train(cfg: TrainConfig, dataset: _offsets.OffsetDataset | None) -> TrainResult:
    wall_start = time.perf_counter()
    acc = make_accelerator(cfg)
    torch.manual_seed(cfg.seed)
    out_dir = Path(cfg.output_dir)
    given = dataset is not None
    dataset = build_dataset(cfg) if dataset is None else dataset
    space = action_space(cfg, dataset)
    module = _modules.build_trainable(cfg, dataset, space)
    params = [p for p in module.parameters() if p.requires_grad]
    o = cfg.optimizer
    optimizer = torch.optim.AdamW(
        params, lr=o.lr, betas=(o.betas[0], o.betas[1]), weight_decay=o.weight_decay, eps=o.eps
    )
    schedule = _schedule.fitted(o, cfg.steps)
    if schedule != o:
        acc.print(
            f"lr schedule fitted to --steps={cfg.steps}: warm-up {schedule.warmup_steps}, "
            f"decay to step {schedule.decay_steps} (configured {o.warmup_steps} / "
            f"{o.decay_steps}; --optimizer.scale_to_steps=false keeps those)"
        )
    scheduler = _schedule.make_scheduler(optimizer, schedule)
    model, optimizer = acc.prepare(module, optimizer)
    start, wall_before = 0, 0.0
    recent: deque[float] = deque(maxlen=LOSS_WINDOW)
    ckpt = _ckpt.last_checkpoint(out_dir) if cfg.resume else None
    if ckpt is not None:
        state = _ckpt.load_checkpoint(ckpt, acc.unwrap_model(model), optimizer.optimizer, scheduler)
        if state.get("world_size", 1) != acc.num_processes:
            acc.print(
                f"note: resuming a {state.get('world_size')}-process run on {acc.num_processes} processes"
            )
        start = int(state["step"])
        recent.extend(state.get("recent_losses", []))
        wall_before = float(state.get("wall_s", 0.0))
        acc.print(f"resuming from {ckpt} (step {start})")
    metrics_path = out_dir / METRICS_FILE
    if acc.is_main_process:
        out_dir.mkdir(parents=True, exist_ok=True)
        _trim_metrics(metrics_path, start)
    config_yaml = draccus.dump(cfg) or ""
    sharded = ShardedBatches(
        dataset, cfg.batch_size, acc.process_index, acc.num_processes, cfg.seed
    )
    batches = _batches(sharded, start * cfg.grad_accum, cfg.num_workers)
    losses: list[float] = []
    bar = tqdm(
        total=cfg.steps,
        initial=start,
        disable=not (cfg.progress and acc.is_main_process),
        desc="train",
    )
    model.train()
    for step in range(start, cfg.steps):
        t0 = time.perf_counter()
        micro_losses, grad_norm = [], torch.tensor(0.0)
        for micro in range(cfg.grad_accum):
            batch = next(batches)
            with acc.accumulate(model):
                out = model(batch, seed=_noise_seed(cfg.seed, step, micro, acc.process_index))
                acc.backward(out["loss"])
                if acc.sync_gradients and o.grad_clip_norm > 0:
                    grad_norm = acc.clip_grad_norm_(params, o.grad_clip_norm)
                optimizer.step()
                optimizer.zero_grad(set_to_none=True)
            micro_losses.append(out["loss"].detach())
        lr = scheduler.get_last_lr()[0]
        scheduler.step()
        loss = acc.gather(torch.stack(micro_losses).mean()[None]).mean().item()
        losses.append(loss)
        recent.append(loss)
        done = step + 1
        bar.update(1)
        bar.set_postfix(loss=f"{loss:.4f}", lr=f"{lr:.2e}")
        if acc.is_main_process and (done % cfg.log_every == 0 or done == cfg.steps):
            rec = {
                "step": done,
                "loss": loss,
                "lr": lr,
                "grad_norm": float(grad_norm),
                "step_time_s": time.perf_counter() - t0,
            }
            with metrics_path.open("a") as f:
                f.write(json.dumps(rec) + "\n")
        if done % cfg.save_every == 0 or done == cfg.steps:
            acc.wait_for_everyone()
            if acc.is_main_process:
                unwrapped = acc.unwrap_model(model)
                wall = wall_before + time.perf_counter() - wall_start
                meta = policy_meta(
                    cfg,
                    dataset,
                    space,
                    steps=done,
                    recent_losses=list(recent),
                    wall_s=wall,
                    given_dataset=given,
                )
                _ckpt.save_checkpoint(
                    out_dir,
                    done,
                    unwrapped,
                    optimizer.optimizer,
                    scheduler,
                    {
                        "world_size": acc.num_processes,
                        "micro_batches": done * cfg.grad_accum,
                        "recent_losses": list(recent),
                        "wall_s": wall,
                    },
                    config_yaml,
                    functools.partial(unwrapped.export, meta=meta),
                    keep_last_n=cfg.keep_last_n,
                )
            acc.wait_for_everyone()
    bar.close()
    return TrainResult(
        start, cfg.steps, losses, out_dir, acc.unwrap_model(model), acc.num_processes
    )
