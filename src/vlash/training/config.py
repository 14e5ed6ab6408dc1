"""Typed training configuration, read from YAML with `--a.b=c` overrides (draccus).

Defaults are the paper's appendix: AdamW lr 5e-5, betas (0.9, 0.95), weight decay 1e-10,
cosine decay with 1,000 warmup steps down to 2.5e-6 over 30,000 steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class DatasetConfig:
    """kind: "lerobot" (a LeRobotDataset v3.0: repo_id, optional local root) or "synthetic"
    (the in-memory reaching task of `vlash.data.synthetic`)."""

    kind: Literal["lerobot", "synthetic"] = "synthetic"
    repo_id: str | None = None
    root: str | None = None
    max_offset: int = 3
    shared_observation: bool = True
    state_from: Literal["state", "action"] = "state"
    synthetic_episodes: int = 16
    synthetic_length: int = 24


@dataclass(frozen=True)
class PolicyConfig:
    """type: small_vla | pi0 | pi05 | smolvla. pretrained_path: a checkpoint directory or a hub
    repo id (LeRobot policies load it with LeRobot's own `from_pretrained`)."""

    type: Literal["small_vla", "pi0", "pi05", "smolvla"] = "small_vla"
    pretrained_path: str | None = None
    horizon: int = 8
    # small_vla sizes
    image_size: int = 32
    patch_size: int = 8
    max_text_len: int = 24
    width: int = 64
    depth: int = 2
    heads: int = 4
    num_steps: int = 10
    # pi0.5 only: the authors' optional zero-initialized state projection
    pi05_state_projection: bool = False


@dataclass(frozen=True)
class OptimizerConfig:
    lr: float = 5e-5
    betas: tuple[float, float] = (0.9, 0.95)
    weight_decay: float = 1e-10
    eps: float = 1e-8
    grad_clip_norm: float = 10.0
    warmup_steps: int = 1000
    decay_steps: int = 30000
    decay_lr: float = 2.5e-6


@dataclass(frozen=True)
class LoRAConfig:
    enabled: bool = False
    r: int = 16
    alpha: int = 32
    dropout: float = 0.0
    target_modules: tuple[str, ...] = ("qkv", "proj")
    modules_to_save: tuple[str, ...] = ("state_in", "action_in", "action_time", "action_out")


@dataclass(frozen=True)
class TrainConfig:
    """batch_size is per process and per micro-step; the effective batch is
    batch_size * grad_accum * processes (* Delta_max + 1 branches in shared mode)."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    lora: LoRAConfig = field(default_factory=LoRAConfig)
    output_dir: str = "outputs/train"
    steps: int = 30000
    batch_size: int = 32
    grad_accum: int = 1
    num_workers: int = 0
    seed: int = 0
    save_every: int = 1000
    log_every: int = 10
    resume: bool = True
    cpu: bool = False
    progress: bool = True
