"""LeRobot policies as vlash trainable modules, LoRA applied once, exported in LeRobot's
checkpoint layout (+ vlash.json).

pi0, pi0.5 and SmolVLA (`lerobot_adapters.PACKED_TYPES`): LeRobot's preprocessor and the packed
shared-observation flow loss over the backbones of `vlash.policies.lerobot_adapters`
(`LeRobotTrainable`). Every other LeRobot type that takes a state input (ACT, diffusion,
GR00T, ...): one offset per sample (state s_t+δ, chunk a_t+δ.., observation o_t), through the
policy's own forward/loss (`OffsetSampleTrainable`). A type without a state input is refused:
VLASH conditions the policy on the rolled-forward state."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from vlash.core import features as _features
from vlash.data import offsets as _offsets
from vlash.policies import packed_flow as _packed_flow
from vlash.policies import pretrained as _pretrained
from vlash.policies.lerobot_adapters import (
    OBS_LANGUAGE_ATTENTION_MASK,
    OBS_LANGUAGE_TOKENS,
    PACKED_TYPES,
    Pi0Backbone,
    Pi05Backbone,
    SmolVLABackbone,
    load_policy,
    normalize_state,
    stack_history,
    takes_state,
    zero_state_projection,
)
from vlash.training import lora as _lora
from vlash.training.config import TrainConfig

_PASSTHROUGH = (_offsets.IS_PAD, _offsets.BRANCH_VALID, _offsets.OFFSET)


def _pad_last(x: Tensor, dim: int) -> Tensor:
    return x if x.shape[-1] >= dim else torch.nn.functional.pad(x, (0, dim - x.shape[-1]))


class LeRobotTrainable(nn.Module):
    """A LeRobot pi0, pi0.5 or SmolVLA policy as a vlash trainable module: `forward(batch, seed)`
    returns the packed shared-observation flow loss (the plain loss for single-offset batches).

    preprocessor: LeRobot's policy preprocessor (normalization + tokenization); None when the
    batch already carries normalized tensors and language tokens (tests).
    """

    policy: Any  # a LeRobot policy, possibly PEFT-wrapped
    state_projection: nn.Linear | None
    state_stats: dict[str, Tensor]

    def __init__(
        self,
        policy: Any,
        preprocessor: Any = None,
        postprocessor: Any = None,
        *,
        pi05_state_projection: bool = False,
    ):
        super().__init__()
        self.policy = policy  # possibly PEFT-wrapped; adapters live inside `base`'s modules
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        base: Any = policy.get_base_model() if hasattr(policy, "get_base_model") else policy
        self._base = [base]  # a list, so the module is not registered twice
        kind = type(base).__name__
        if kind == "PI0Policy":
            self.backbone: Any = Pi0Backbone(base.model)
        elif kind == "SmolVLAPolicy":
            self.backbone = SmolVLABackbone(base.model)
        elif kind == "PI05Policy":
            self.state_projection = zero_state_projection(base) if pi05_state_projection else None
            self.backbone = Pi05Backbone(base.model, self.state_projection)
        else:
            raise ValueError(
                f"no packed adapter for {kind}; available: PI0Policy, PI05Policy, SmolVLAPolicy"
            )

    @property
    def base(self) -> Any:
        return self._base[0]

    def inputs(self, batch: dict[str, Any]) -> dict[str, Any]:
        """Raw (or preprocessed) offset batch -> observation tuple, state, actions and masks."""
        keep = {k: batch[k] for k in _PASSTHROUGH if k in batch}
        branch_state = torch.as_tensor(batch[_features.STATE])
        if self.preprocessor is not None:
            batch = dict(batch)
            shared_pi05 = isinstance(self.backbone, Pi05Backbone) and branch_state.dim() == 3
            if shared_pi05:
                # the prompt carries s_t (offset 0): LeRobot tokenizes one state per sample
                batch[_features.STATE] = branch_state[:, 0]
            batch = self.preprocessor(batch)
            if shared_pi05:
                # each branch's s_t+d, normalized by the preprocessor's own normalizer step,
                # reaches the expert through the state projection
                device = batch[OBS_LANGUAGE_TOKENS].device
                batch[_features.STATE] = normalize_state(
                    self.preprocessor, branch_state.float().to(device)
                )
        cfg = self.base.config
        prep = getattr(self.base, "_preprocess_images", None) or self.base.prepare_images
        images, img_masks = prep(batch)  # LeRobot's own image path
        device = images[0].device
        state = _pad_last(
            torch.as_tensor(batch[_features.STATE]).float().to(device), cfg.max_state_dim
        )
        actions = torch.as_tensor(batch[_features.ACTION]).float().to(device)
        single = actions.dim() == 3
        action_dim = actions.shape[-1]
        actions = _pad_last(actions, cfg.max_action_dim)
        if single:
            state, actions = state[:, None], actions[:, None]
        out = {
            "observation": (
                images,
                img_masks,
                batch[OBS_LANGUAGE_TOKENS].to(device),
                batch[OBS_LANGUAGE_ATTENTION_MASK].to(device).bool(),
            ),
            "state": state,
            "actions": actions,
            "dim_mask": torch.arange(cfg.max_action_dim, device=device) < action_dim,
        }
        if _offsets.IS_PAD in keep:
            out["action_is_pad"] = (
                torch.as_tensor(keep[_offsets.IS_PAD]).bool().to(device).reshape(actions.shape[:3])
            )
        if _offsets.BRANCH_VALID in keep:
            out["branch_valid"] = (
                torch.as_tensor(keep[_offsets.BRANCH_VALID])
                .bool()
                .to(device)
                .reshape(actions.shape[:2])
            )
        return out

    def flow_loss(
        self,
        batch: dict[str, Any],
        noise: Tensor | None = None,
        time: Tensor | None = None,
        generator=None,
    ):
        x = self.inputs(batch)
        return _packed_flow.packed_flow_loss(
            self.backbone,
            x["observation"],
            x["state"],
            x["actions"],
            noise=noise,
            time=time,
            action_is_pad=x.get("action_is_pad"),
            branch_valid=x.get("branch_valid"),
            dim_mask=x["dim_mask"],
            generator=generator,
        )

    def forward(self, batch: dict[str, Any], seed: int) -> dict[str, Tensor]:
        device = next(self.policy.parameters()).device
        g = torch.Generator(device=device).manual_seed(seed)
        out = self.flow_loss(batch, generator=g)
        return {"loss": out.loss, "valid_branches": out.valid.sum()}

    def export(self, directory: Path, meta: _pretrained.PolicyMeta) -> None:
        """LeRobot's checkpoint layout (config.json + model.safetensors + processors) + vlash.json."""
        export_lerobot(self, directory, meta)


def export_lerobot(module: Any, directory: Path, meta: _pretrained.PolicyMeta) -> None:
    """A trainable's LeRobot policy (LoRA merged) + its processors + vlash.json in LeRobot's
    checkpoint layout; a pi0.5 with the state projection as type ``vlash_pi05``."""
    policy = _lora.merged_copy(module.policy)
    projection = getattr(module, "state_projection", None)
    if projection is None:
        policy.save_pretrained(str(directory))
    else:  # its own LeRobot type: LeRobot cannot run it without the projection
        from vlash.policies.vlash_pi05 import modeling_vlash_pi05

        modeling_vlash_pi05.save_pretrained(policy, projection, directory)
    for proc in (module.preprocessor, module.postprocessor):
        if proc is not None:
            proc.save_pretrained(str(directory))
    if _lora.is_lora(module.policy):
        _lora.save_adapters(module.policy, directory / "adapter")
    _pretrained.write_meta(directory, meta)


class OffsetSampleTrainable(nn.Module):
    """Any LeRobot policy that takes a state, on single-offset batches: each sample is one
    offset δ of the offset dataset (state s_t+δ, chunk a_t+δ.., observation o_t), run through
    LeRobot's preprocessor and the policy's own `forward(batch) -> (loss, info)` (ACT's L1 +
    KL, diffusion's denoising loss, GR00T's flow loss, ...). The global torch RNG is seeded
    from `seed` at every step (LeRobot's losses draw their noise from it)."""

    policy: Any

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any):
        super().__init__()
        self.policy = policy
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        base: Any = policy.get_base_model() if hasattr(policy, "get_base_model") else policy
        self._base = [base]

    @property
    def base(self) -> Any:
        return self._base[0]

    def inputs(self, batch: dict[str, Any]) -> dict[str, Any]:
        """The offset batch as the policy's forward reads it (preprocessed, time axis added
        where the policy reads an observation history)."""
        raw = {k: v for k, v in batch.items() if k not in (_offsets.OFFSET, _offsets.BRANCH_VALID)}
        if self.preprocessor is not None:
            raw = self.preprocessor(raw)
        device = next(self.policy.parameters()).device
        out = {k: v.to(device) if isinstance(v, Tensor) else v for k, v in raw.items()}
        if _offsets.IS_PAD in out:
            out[_offsets.IS_PAD] = torch.as_tensor(out[_offsets.IS_PAD]).bool().to(device)
        return stack_history(out, self.base.config)

    def forward(self, batch: dict[str, Any], seed: int) -> dict[str, Tensor]:
        torch.manual_seed(seed)
        x = self.inputs(batch)
        loss, _ = self.policy(x)
        n = torch.as_tensor(batch[_features.ACTION]).shape[0]
        return {"loss": loss, "valid_branches": torch.tensor(n)}

    def export(self, directory: Path, meta: _pretrained.PolicyMeta) -> None:
        export_lerobot(self, directory, meta)


def training_chunk(config: Any) -> int:
    """The chunk length the policy's loss is trained on (its action_delta_indices), which must
    start at the current step: the offset dataset's chunk is a_t+δ, ..., a_t+δ+H-1."""
    indices = list(getattr(config, "action_delta_indices", None) or [])
    if not indices:
        raise ValueError(f"{type(config).__name__} declares no action chunk (action_delta_indices)")
    if indices[0] != 0 or indices != list(range(len(indices))):
        raise ValueError(
            f"{getattr(config, 'type', type(config).__name__)} trains on actions "
            f"{indices[0]}..{indices[-1]} relative to the observation (an observation history: "
            "n_obs_steps > 1); offsets fine-tuning needs chunks that start at the observed "
            "step: set n_obs_steps=1"
        )
    return len(indices)


def build_trainable(cfg: TrainConfig, dataset: _offsets.OffsetDataset) -> nn.Module:
    """Trainer entry point for LeRobot policy types (pretrained_path is required): the packed
    trainable for pi0 / pi0.5 / SmolVLA, the per-offset-sample one for every other type that
    takes a state input."""
    p = cfg.policy
    if not p.pretrained_path:
        raise ValueError(f"policy.pretrained_path is required for policy.type={p.type}")
    stats = {k: {s: torch.as_tensor(v) for s, v in d.items()} for k, d in dataset.stats().items()}
    loaded = load_policy(p.type, p.pretrained_path, stats)
    policy: Any = loaded[0]
    pre, post = loaded[1], loaded[2]
    if not takes_state(policy.config):
        raise ValueError(
            f"policy.type={p.type}: this checkpoint takes no state input (observation.state); "
            "VLASH conditions the policy on the rolled-forward robot state, so offsets "
            "fine-tuning needs a policy that reads one"
        )
    packed = p.type in PACKED_TYPES
    chunk = policy.config.chunk_size if packed else training_chunk(policy.config)
    if chunk != dataset.config.horizon:
        raise ValueError(
            f"dataset horizon {dataset.config.horizon} != the policy's training chunk {chunk}; "
            "set policy.horizon to it"
        )
    if not packed and dataset.config.shared_observation:
        raise ValueError(
            f"policy.type={p.type} trains one offset per sample (shared-observation packing "
            f"is for {list(PACKED_TYPES)}): set dataset.shared_observation=false"
        )
    if cfg.lora.enabled:
        policy = _lora.apply_lora(policy, cfg.lora)
    if not packed:
        if p.pi05_state_projection:
            raise ValueError("policy.pi05_state_projection is for policy.type=pi05")
        return OffsetSampleTrainable(policy, pre, post)
    module = LeRobotTrainable(policy, pre, post, pi05_state_projection=p.pi05_state_projection)
    module.state_stats = {k: v.float() for k, v in stats[_features.STATE].items()}
    return module
