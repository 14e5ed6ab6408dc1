"""The training loop: offset dataset -> trainable module -> AdamW + cosine schedule, with
gradient accumulation (no_sync between micro-steps), accelerate for multiple processes,
checkpoints that resume exactly (same batches, offsets, noise and flow times), metrics in
`metrics.jsonl`, and a progress bar.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import draccus
import numpy as np
import torch
from tqdm import tqdm

from vlash.data import offsets as _offsets
from vlash.data import synthetic as _synthetic
from vlash.training import checkpoint as _ckpt
from vlash.training import modules as _modules
from vlash.training import schedule as _schedule
from vlash.training.config import TrainConfig

METRICS_FILE = "metrics.jsonl"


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
    else:
        raise ValueError(f"unknown dataset kind {d.kind!r}")
    ocfg = _offsets.OffsetConfig(
        max_offset=d.max_offset,
        horizon=cfg.policy.horizon,
        shared_observation=d.shared_observation,
        state_from=d.state_from,
    )
    return _offsets.OffsetDataset(source, ocfg, seed=cfg.seed)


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
        return torch.utils.data.default_collate([self.dataset[int(i)] for i in self.indices(k)])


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


def train(cfg: TrainConfig) -> TrainResult:
    from accelerate import Accelerator

    acc = Accelerator(cpu=cfg.cpu, gradient_accumulation_steps=cfg.grad_accum)
    torch.manual_seed(cfg.seed)
    out_dir = Path(cfg.output_dir)
    dataset = build_dataset(cfg)
    module = _modules.build_trainable(cfg, dataset)
    params = [p for p in module.parameters() if p.requires_grad]
    o = cfg.optimizer
    optimizer = torch.optim.AdamW(
        params, lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay, eps=o.eps
    )
    scheduler = _schedule.make_scheduler(optimizer, o)
    model, optimizer = acc.prepare(module, optimizer)
    start = 0
    ckpt = _ckpt.latest_checkpoint(out_dir) if cfg.resume else None
    if ckpt is not None:
        state = _ckpt.load_checkpoint(ckpt, acc.unwrap_model(model), optimizer.optimizer, scheduler)
        if state.get("world_size", 1) != acc.num_processes:
            acc.print(
                f"note: resuming a {state.get('world_size')}-process run on {acc.num_processes} processes"
            )
        start = int(state["step"])
        acc.print(f"resuming from {ckpt} (step {start})")
    metrics_path = out_dir / METRICS_FILE
    if acc.is_main_process:
        out_dir.mkdir(parents=True, exist_ok=True)
        _trim_metrics(metrics_path, start)
    config_yaml = draccus.dump(cfg)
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
                _ckpt.save_checkpoint(
                    out_dir,
                    done,
                    unwrapped,
                    optimizer.optimizer,
                    scheduler,
                    {"world_size": acc.num_processes, "micro_batches": done * cfg.grad_accum},
                    config_yaml,
                    unwrapped.export,
                )
            acc.wait_for_everyone()
    bar.close()
    return TrainResult(
        start, cfg.steps, losses, out_dir, acc.unwrap_model(model), acc.num_processes
    )
