"""Trainable policy modules: `forward(batch, seed) -> {"loss": ...}` plus `export(dir)`.

The trainer only ever calls the (possibly DDP-wrapped) module's forward, so gradient
synchronization is never bypassed, in plain and in packed shared-observation mode alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from vlash.core import features as _features
from vlash.data import offsets as _offsets
from vlash.policies import small_vla as _small_vla
from vlash.training import lora as _lora
from vlash.training.config import TrainConfig


class SmallVLATrainable(nn.Module):
    """The small VLA with its normalizer; `model` may be a PEFT-wrapped SmallVLA."""

    def __init__(
        self, model: nn.Module, config: _small_vla.SmallVLAConfig, normalizer: _small_vla.Normalizer
    ):
        super().__init__()
        self.model = model
        self.vla_config = config
        self.normalizer = normalizer

    def forward(self, batch: dict[str, Any], seed: int) -> dict[str, torch.Tensor]:
        device = next(self.model.parameters()).device
        inputs = _small_vla.prepare_batch(batch, self.vla_config, self.normalizer, device)
        g = torch.Generator(device=device).manual_seed(seed)
        out = self.model.loss(inputs, generator=g)
        return {"loss": out.loss, "valid_branches": out.valid.sum()}

    def export(self, directory: Path) -> None:
        _small_vla.save_pretrained(directory, _lora.merged_copy(self.model), self.normalizer)
        if _lora.is_lora(self.model):
            _lora.save_adapters(self.model, directory / "adapter")


def _dims(dataset: _offsets.OffsetDataset) -> tuple[int, int, int]:
    obs = dataset.source.observation(0)
    cams = len([k for k in obs if k.startswith(_features.IMAGES_PREFIX)])
    return dataset.source.state.shape[1], dataset.source.action.shape[1], cams


def build_trainable(cfg: TrainConfig, dataset: _offsets.OffsetDataset) -> nn.Module:
    """The policy named by cfg.policy, normalization from the dataset, LoRA applied once."""
    p = cfg.policy
    normalizer = _small_vla.Normalizer.from_stats(dataset.stats())
    if p.type == "small_vla":
        if p.pretrained_path:
            model, _ = _small_vla.load_pretrained(p.pretrained_path)
        else:
            state_dim, action_dim, cams = _dims(dataset)
            model = _small_vla.SmallVLA(
                _small_vla.SmallVLAConfig(
                    state_dim=state_dim,
                    action_dim=action_dim,
                    horizon=p.horizon,
                    num_cameras=cams,
                    image_size=p.image_size,
                    patch_size=p.patch_size,
                    max_text_len=p.max_text_len,
                    width=p.width,
                    depth=p.depth,
                    heads=p.heads,
                    num_steps=p.num_steps,
                )
            )
        vla_config = model.config
        if cfg.lora.enabled:
            model = _lora.apply_lora(model, cfg.lora)
        return SmallVLATrainable(model, vla_config, normalizer)
    from vlash.policies import lerobot_adapters

    return lerobot_adapters.build_trainable(cfg, dataset)
