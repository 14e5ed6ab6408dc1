"""Exact RTC for LeRobot flow policies (pi0, pi0.5, SmolVLA): a differentiable vlash
velocity function built from LeRobot's own model pieces, for `vlash.core.rtc.guided_sample`.

The prefix (images + language, and for SmolVLA the state) is encoded once into a KV cache,
exactly as LeRobot's `sample_actions` does; every velocity call then runs LeRobot's
`denoise_step` on that cache, so autograd gives the real vector-Jacobian product through
the action expert. LeRobot's time is mirrored (its s = 1 - t runs noise -> data from 1 to 0)
and its velocity is eps - a, hence v_vlash(x, t) = -denoise_step(x, 1 - t).

pi0.5 with vlash's state projection (offset fine-tuning, `Pi05Backbone`) runs
`pi05_denoise_step` instead: LeRobot's own denoise step with the projected state added to
the adaRMS condition (LeRobot's `denoise_step` computes that condition inside, so it cannot
take it), made of the same LeRobot pieces. With a zero projection it is LeRobot's step.

`sample_chunk` is the one sampling loop (plain Euler, or RTC-guided with the soft or hard
prefix mask of `ExactRTCConfig`); `LeRobotChunkPolicy` calls it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor

from vlash.core import features as _features
from vlash.core import flow as _flow
from vlash.core import rtc as _rtc
from vlash.core.flow import VelocityFn
from vlash.core.rtc import RTCMask  # one definition of the masks (core.rtc)

OBS_LANGUAGE_TOKENS = "observation.language.tokens"
OBS_LANGUAGE_ATTENTION_MASK = "observation.language.attention_mask"

PolicyKind = Literal["pi0", "pi05", "smolvla"]
_KINDS: dict[str, PolicyKind] = {
    "PI0Policy": "pi0",
    "PI05Policy": "pi05",
    "VlashPi05Policy": "pi05",  # vlash_pi05: pi0.5 with the state projection
    "SmolVLAPolicy": "smolvla",
}


def policy_kind(policy: Any) -> PolicyKind:
    """pi0 / pi05 / smolvla from the LeRobot policy class."""
    name = type(policy).__name__
    if name not in _KINDS:
        raise ValueError(f"no exact-RTC support for {name}; available: {sorted(_KINDS)}")
    return _KINDS[name]


@dataclass
class PrefixCache:
    """The encoded prefix of one observation batch (LeRobot's KV cache and its pad mask)."""

    kind: PolicyKind
    prefix_pad_masks: Tensor
    past_key_values: Any
    state: Tensor | None  # pi0 feeds the state to every denoise step; None otherwise


def _images(policy: Any, batch: dict[str, Tensor]) -> tuple[list[Tensor], list[Tensor]]:
    prep = getattr(policy, "_preprocess_images", None) or policy.prepare_images
    return prep(batch)


@torch.no_grad()
def encode_prefix(policy: Any, batch: dict[str, Tensor]) -> PrefixCache:
    """Run LeRobot's prefix path once (embed_prefix + the backbone forward with use_cache), as
    its `sample_actions` does. `batch`: preprocessed (normalized, tokenized) observations."""
    from lerobot.policies.common.vla_utils import make_att_2d_masks

    kind = policy_kind(policy)
    model = policy.model
    images, img_masks = _images(policy, batch)
    tokens, masks = batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK]
    state = policy.prepare_state(batch) if kind in ("pi0", "smolvla") else None
    if kind == "smolvla":
        embs, pad, att = model.embed_prefix(images, img_masks, tokens, masks, state=state)
    else:
        embs, pad, att = model.embed_prefix(images, img_masks, tokens, masks)
    att_2d = make_att_2d_masks(pad, att)
    pos = torch.cumsum(pad, dim=1) - 1
    if kind == "smolvla":
        _, kv = model.vlm_with_expert.forward(
            attention_mask=att_2d,
            position_ids=pos,
            past_key_values=None,
            inputs_embeds=[embs, None],
            use_cache=model.config.use_cache,
        )
        return PrefixCache(kind, pad, kv, None)
    from lerobot.policies.common.vla_utils import prepare_attention_masks_4d

    pwe = model.paligemma_with_expert
    pwe.paligemma.model.language_model.config._attn_implementation = "eager"  # as LeRobot does
    _, kv = pwe.forward(
        attention_mask=prepare_attention_masks_4d(att_2d),
        position_ids=pos,
        past_key_values=None,
        inputs_embeds=[embs, None],
        use_cache=True,
    )
    return PrefixCache(kind, pad, kv, state if kind == "pi0" else None)


@dataclass(frozen=True)
class ExactRTCConfig:
    """How `LeRobotChunkPolicy` runs RTC. mask: `RTCMask` (soft: PI's prefix weights; hard: 1
    on the frozen prefix only). beta: the guidance-weight cap
    (PI: 5). num_steps: Euler steps (None: the policy's own num_inference_steps / num_steps)."""

    mask: RTCMask = "soft"
    beta: float = 5.0
    num_steps: int | None = None

    def __post_init__(self) -> None:
        if self.mask not in ("soft", "hard"):
            raise ValueError(f"mask must be 'soft' or 'hard', got {self.mask!r}")
        if self.beta <= 0:
            raise ValueError(f"beta must be > 0, got {self.beta}")
        if self.num_steps is not None and self.num_steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {self.num_steps}")


def pi05_denoise_step(
    model: Any, prefix: PrefixCache, x_t: Tensor, timestep: Tensor, cond_offset: Tensor
) -> Tensor:
    """LeRobot's pi0.5 `denoise_step` (same pieces, same order) with `cond_offset` [B, width]
    (the projected offset state) added to the adaRMS condition of the action expert."""
    from lerobot.policies.common.vla_utils import (
        clone_past_key_values,
        make_att_2d_masks,
        prepare_attention_masks_4d,
    )

    suffix, s_pad, s_att, cond = model.embed_suffix(x_t, timestep)
    cond = cond + cond_offset.to(cond.dtype)
    pad = prefix.prefix_pad_masks
    b, p, n = pad.shape[0], pad.shape[1], s_pad.shape[1]
    mask = torch.cat([pad[:, None, :].expand(b, n, p), make_att_2d_masks(s_pad, s_att)], dim=2)
    pos = torch.sum(pad, dim=-1)[:, None] + torch.cumsum(s_pad, dim=1) - 1
    pwe = model.paligemma_with_expert
    pwe.gemma_expert.model.config._attn_implementation = "eager"  # as LeRobot's step does
    (_, out), _ = pwe.forward(
        attention_mask=prepare_attention_masks_4d(mask),
        position_ids=pos,
        past_key_values=clone_past_key_values(prefix.past_key_values),
        inputs_embeds=[None, suffix],
        use_cache=False,
        adarms_cond=[None, cond],
    )
    return model.action_out_proj(out[:, -model.config.chunk_size :].to(torch.float32))


def velocity_fn(
    policy: Any,
    prefix: PrefixCache,
    denoise_step: Callable[..., Tensor] | None = None,
    *,
    cond_offset: Tensor | None = None,
) -> VelocityFn:
    """v_vlash(x, t) = -denoise_step(prefix, x, 1 - t), differentiable in x ([B, H, max_action_dim]).
    `denoise_step`: LeRobot's `model.denoise_step` (default) or a torch.compile'd version of it.
    `cond_offset`: pi0.5 only, the projected state added to the adaRMS condition
    (`pi05_denoise_step`)."""
    if cond_offset is not None:
        if prefix.kind != "pi05":
            raise ValueError(f"cond_offset is for pi0.5 only, not {prefix.kind}")
        model, offset = policy.model, cond_offset

        def v_proj(x: Tensor, t: Tensor) -> Tensor:
            return -pi05_denoise_step(model, prefix, x, (1.0 - t).to(torch.float32), offset).to(
                x.dtype
            )

        return v_proj
    step = denoise_step or policy.model.denoise_step

    def v(x: Tensor, t: Tensor) -> Tensor:
        s = (1.0 - t).to(torch.float32)
        kw = dict(prefix_pad_masks=prefix.prefix_pad_masks, past_key_values=prefix.past_key_values)
        if prefix.kind == "pi0":
            out = step(state=prefix.state, x_t=x, timestep=s, **kw)
        else:
            out = step(x_t=x, timestep=s, **kw)
        return -out.to(x.dtype)

    return v


def num_steps_of(policy: Any) -> int:
    """The policy's own number of Euler steps (pi0/pi0.5 num_inference_steps, SmolVLA num_steps)."""
    cfg = policy.config
    return int(getattr(cfg, "num_inference_steps", None) or cfg.num_steps)


def sample_chunk(
    policy: Any,
    batch: dict[str, Tensor],
    *,
    noise: Tensor | None = None,
    num_steps: int | None = None,
    previous: Tensor | None = None,
    weights: Tensor | None = None,
    beta: float = 5.0,
    cond_offset: Tensor | None = None,
    denoise_step: Callable[..., Tensor] | None = None,
) -> Tensor:
    """A chunk [B, H, max_action_dim] in the model's normalized space: Euler sampling over
    LeRobot's prefix cache and denoiser, RTC-guided (the real VJP) toward `previous`
    ([B, H, A <= max_action_dim], zero-padded here) with `weights` ([H] or [B, H]) when given.
    `batch`: preprocessed (normalized, tokenized) observations."""
    cfg = policy.config
    prefix = encode_prefix(policy, batch)
    b = prefix.prefix_pad_masks.shape[0]
    device = prefix.prefix_pad_masks.device
    steps = num_steps or num_steps_of(policy)
    if noise is None:
        noise = torch.randn(b, cfg.chunk_size, cfg.max_action_dim, device=device)
    noise = noise.to(device)
    v = velocity_fn(policy, prefix, denoise_step, cond_offset=cond_offset)
    if previous is None:
        with torch.no_grad():
            return _flow.euler_sample(v, noise, steps)
    if weights is None:
        raise ValueError("RTC guidance needs weights with the previous chunk")
    a = previous.shape[-1]
    target = torch.nn.functional.pad(previous.to(device, noise.dtype), (0, cfg.max_action_dim - a))
    return _rtc.guided_sample(v, noise, target, weights.to(device, noise.dtype), steps, beta)


def guided_chunk(
    policy: Any,
    batch: dict[str, Tensor],
    previous: Tensor,
    weights: Tensor,
    *,
    beta: float = 5.0,
    num_steps: int | None = None,
    noise: Tensor | None = None,
    denoise_step: Callable[..., Tensor] | None = None,
) -> Tensor:
    """Exact RTC chunk [B, H, action_dim]: guided Euler sampling toward `previous` ([B, H,
    action_dim], the previous chunk aligned to the new one, in the model's normalized space)
    with prefix `weights` ([H] or [B, H], from `vlash.core.rtc.prefix_weights`)."""
    out = sample_chunk(
        policy,
        batch,
        noise=noise,
        num_steps=num_steps,
        previous=previous,
        weights=weights,
        beta=beta,
        denoise_step=denoise_step,
    )
    return out[..., : previous.shape[-1]]


def action_dim(policy: Any) -> int:
    """The policy's unpadded action dimension."""
    return int(policy.config.output_features[_features.ACTION].shape[0])
