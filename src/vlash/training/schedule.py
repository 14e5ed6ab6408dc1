"""Cosine decay with linear warmup (the paper's schedule): peak lr after `warmup_steps`,
then cosine down to `decay_lr` at `decay_steps`, constant afterwards."""

from __future__ import annotations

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


def make_scheduler(
    optimizer: torch.optim.Optimizer, cfg: OptimizerConfig
) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_at(step, cfg) / cfg.lr)
