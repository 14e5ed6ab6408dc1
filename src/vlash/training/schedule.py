"""Cosine decay with linear warmup (the paper's schedule): peak lr after `warmup_steps`,
then cosine down to `decay_lr` at `decay_steps`, constant afterwards. A run shorter than
`decay_steps` gets the schedule compressed to its length (`fitted`)."""

from __future__ import annotations

import dataclasses
import math

import torch

from vlash.training.config import OptimizerConfig


def lr_at(step: int, cfg: OptimizerConfig) -> float:
    """Learning rate used by optimizer step `step` (0-based)."""
    if cfg.warmup_steps > 0 and step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / (cfg.warmup_steps + 1)
    span = max(1, cfg.decay_steps - cfg.warmup_steps)
    progress = min(1.0, (step - cfg.warmup_steps) / span)
    cosine = 0.5 * (1.0 + math.cos(math.pi * progress))
    return cfg.decay_lr + (cfg.lr - cfg.decay_lr) * cosine


def fitted(cfg: OptimizerConfig, steps: int) -> OptimizerConfig:
    """The schedule a run of `steps` optimizer steps uses: with `scale_to_steps` and fewer
    steps than `decay_steps`, decay ends at the last step and warm-up shrinks by the same
    factor (LeRobot's rule); else `cfg` unchanged."""
    if not cfg.scale_to_steps or steps >= cfg.decay_steps or steps < 1:
        return cfg
    factor = steps / cfg.decay_steps
    return dataclasses.replace(
        cfg, warmup_steps=int(cfg.warmup_steps * factor), decay_steps=int(steps)
    )


def make_scheduler(
    optimizer: torch.optim.Optimizer, cfg: OptimizerConfig
) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_at(step, cfg) / cfg.lr)
