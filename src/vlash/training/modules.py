"""Trainable policy modules: `forward(batch, seed) -> {"loss": ...}` plus `export(dir, meta)`.

The trainer only ever calls the (possibly DDP-wrapped) module's forward, so gradient
synchronization is never bypassed, in plain and in packed shared-observation mode alike.
`build_trainable` builds the one cfg.policy.type names: small_vla and flow_mixer here,
the LeRobot policies in `vlash.training.lerobot`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from vlash.core import features as _features
from vlash.core.action_space import ActionSpace
from vlash.data import offsets as _offsets
from vlash.policies import flow_mixer as _flow_mixer
from vlash.policies import pretrained as _pretrained
from vlash.policies import small_vla as _small_vla
from vlash.training import lora as _lora
from vlash.training.config import TrainConfig


class SmallVLATrainable(nn.Module):
    """The small VLA with its normalizer; `model` may be a PEFT-wrapped SmallVLA."""

    model: Any

    def __init__(
        self,
        model: nn.Module,
        config: _small_vla.SmallVLAConfig,
        normalizer: _small_vla.Normalizer,
        *,
        state_noise: float = 0.0,
        image_shift: int = 0,
    ):
        super().__init__()
        self.model = model
        self.vla_config = config
        self.normalizer = normalizer
        self.state_noise = state_noise
        self.image_shift = image_shift

    def forward(self, batch: dict[str, Any], seed: int) -> dict[str, torch.Tensor]:
        device = next(self.model.parameters()).device
        inputs = _small_vla.prepare_batch(batch, self.vla_config, self.normalizer, device)
        g = torch.Generator(device=device).manual_seed(seed)
        if self.training:
            inputs = _small_vla.augment(inputs, self.state_noise, self.image_shift, g)
        out = self.model.loss(inputs, generator=g)
        return {"loss": out.loss, "valid_branches": out.valid.sum()}

    def export(self, directory: Path, meta: _pretrained.PolicyMeta) -> None:
        merged = _lora.merged_copy(self.model)
        _pretrained.write_small_vla(directory, merged, self.normalizer, meta)
        if _lora.is_lora(self.model):
            _lora.save_adapters(self.model, directory / "adapter")


class FlowMixerTrainable(nn.Module):
    """The flow mixer on single-offset batches: observation vector = robot state at t + d
    (+ environment state at t), chunk at t + d. The policy's generator is re-seeded from
    `seed` at every step, so noise and flow times resume exactly."""

    def __init__(self, policy: _flow_mixer.FlowMixerPolicy):
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict[str, Any], seed: int) -> dict[str, torch.Tensor]:
        obs = torch.as_tensor(batch[_features.STATE]).float()
        if self.policy.cfg.env_dim:
            obs = torch.cat([obs, torch.as_tensor(batch[_features.ENV_STATE]).float()], dim=-1)
        self.policy.generator.manual_seed(seed)
        actions = torch.as_tensor(batch[_features.ACTION]).float()
        prefix = batch.get(_offsets.PREFIX_LEN)
        loss = self.policy.loss(
            obs,
            actions,
            torch.as_tensor(batch[_offsets.IS_PAD]),
            None if prefix is None else torch.as_tensor(prefix),
        )
        return {"loss": loss, "valid_branches": torch.tensor(actions.shape[0])}

    def export(self, directory: Path, meta: _pretrained.PolicyMeta) -> None:
        _pretrained.write_flow_mixer(directory, self.policy, meta)


def _dims(dataset: _offsets.OffsetDataset) -> tuple[int, int, int]:
    obs = dataset.source.observation(0)
    cams = len([k for k in obs if k.startswith(_features.IMAGES_PREFIX)])
    return dataset.source.state.shape[1], dataset.source.action.shape[1], cams


def _small_vla_trainable(cfg: TrainConfig, dataset: _offsets.OffsetDataset) -> SmallVLATrainable:
    p = cfg.policy
    normalizer = _small_vla.Normalizer.from_stats(dataset.stats())
    if p.pretrained_path:
        loaded, _ = _pretrained.load(p.pretrained_path)
        model = loaded.model
    else:
        state_dim, action_dim, cams = _dims(dataset)
        sizes: dict[str, Any] = {"width": p.width, "num_steps": p.num_steps}
        model = _small_vla.SmallVLA(
            _small_vla.SmallVLAConfig(
                state_dim=state_dim,
                action_dim=action_dim,
                horizon=p.horizon,
                num_cameras=cams,
                image_size=p.image_size,
                patch_size=p.patch_size,
                max_text_len=p.max_text_len,
                depth=p.depth,
                heads=p.heads,
                encoder=p.image_encoder,
                keypoints=p.keypoints,
                **{k: v for k, v in sizes.items() if v is not None},
            )
        )
    if p.init_encoder:
        _small_vla.load_encoder(model, p.init_encoder)
    if model.config.max_prefix != cfg.rtc_train.max_delay:  # training-time RTC
        model.config = dataclasses.replace(model.config, max_prefix=cfg.rtc_train.max_delay)
    vla_config = model.config
    if cfg.lora.enabled:
        model = _lora.apply_lora(model, cfg.lora)
    return SmallVLATrainable(
        model, vla_config, normalizer, state_noise=p.state_noise, image_shift=p.image_shift
    )


def _flow_mixer_trainable(
    cfg: TrainConfig, dataset: _offsets.OffsetDataset, action_space: ActionSpace
) -> FlowMixerTrainable:
    p = cfg.policy
    if cfg.lora.enabled:
        raise ValueError("lora.enabled is not supported for policy.type=flow_mixer")
    if p.pretrained_path:
        raise ValueError("policy.pretrained_path is not supported for policy.type=flow_mixer")
    if dataset.config.shared_observation:
        raise ValueError(
            "policy.type=flow_mixer trains on single-offset samples: set "
            "dataset.shared_observation=false"
        )
    src = dataset.source
    env = src.low_dim.get(_features.ENV_STATE)
    state = src.state.double().numpy()
    obs = state if env is None else np.concatenate([state, env.double().numpy()], axis=1)
    sizes: dict[str, Any] = {"width": p.width, "num_steps": p.num_steps}
    fm_cfg = _flow_mixer.FlowMixerConfig(
        state_dim=state.shape[1],
        env_dim=0 if env is None else env.shape[1],
        action_dim=src.action.shape[1],
        horizon=p.horizon,
        num_blocks=p.num_blocks,
        token_hidden=p.token_hidden,
        channel_hidden=p.channel_hidden,
        max_prefix=cfg.rtc_train.max_delay,
        **{k: v for k, v in sizes.items() if v is not None},
    )
    normalizer = _flow_mixer.fit_normalizer(obs, src.action.double().numpy())
    return FlowMixerTrainable(
        _flow_mixer.FlowMixerPolicy(fm_cfg, action_space, normalizer, seed=cfg.seed)
    )


def build_trainable(
    cfg: TrainConfig, dataset: _offsets.OffsetDataset, action_space: ActionSpace
) -> nn.Module:
    """The policy named by cfg.policy, normalization from the dataset, LoRA applied once."""
    if cfg.policy.type == "small_vla":
        return _small_vla_trainable(cfg, dataset)
    if cfg.policy.type == "flow_mixer":
        return _flow_mixer_trainable(cfg, dataset, action_space)
    if cfg.rtc_train.max_delay > 0:
        raise ValueError(
            f"rtc_train.max_delay > 0 (training-time RTC) is supported for policy.type "
            f"small_vla and flow_mixer, not {cfg.policy.type!r}: LeRobot's action experts take "
            "one flow time per chunk"
        )
    from vlash.training import lerobot as _lerobot

    return _lerobot.build_trainable(cfg, dataset)
