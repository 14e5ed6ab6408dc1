"""Exact RTC for LeRobot flow policies (pi0, pi0.5, SmolVLA): a differentiable vlash
velocity function built from LeRobot's own model pieces, for `vlash.core.rtc.guided_sample`.

The prefix (images + language, and for SmolVLA the state) is encoded once into a KV cache,
exactly as LeRobot's `sample_actions` does; every velocity call then runs LeRobot's
`denoise_step` on that cache, so autograd gives the real vector-Jacobian product through
the action expert. LeRobot's time is mirrored (its s = 1 - t runs noise -> data from 1 to 0)
and its velocity is eps - a, hence v_vlash(x, t) = -denoise_step(x, 1 - t).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor

from vlash.core import features as _features
from vlash.core import rtc as _rtc
from vlash.core.flow import VelocityFn

OBS_LANGUAGE_TOKENS = "observation.language.tokens"
OBS_LANGUAGE_ATTENTION_MASK = "observation.language.attention_mask"

PolicyKind = Literal["pi0", "pi05", "smolvla"]
_KINDS: dict[str, PolicyKind] = {
    "PI0Policy": "pi0",
    "PI05Policy": "pi05",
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


def velocity_fn(
    policy: Any, prefix: PrefixCache, denoise_step: Callable[..., Tensor] | None = None
) -> VelocityFn:
    """v_vlash(x, t) = -denoise_step(prefix, x, 1 - t), differentiable in x ([B, H, max_action_dim]).
    `denoise_step`: LeRobot's `model.denoise_step` (default) or a torch.compile'd version of it."""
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
    cfg = policy.config
    prefix = encode_prefix(policy, batch)
    b = prefix.prefix_pad_masks.shape[0]
    device = prefix.prefix_pad_masks.device
    a = previous.shape[-1]
    steps = num_steps or getattr(cfg, "num_inference_steps", None) or cfg.num_steps
    if noise is None:
        noise = torch.randn(b, cfg.chunk_size, cfg.max_action_dim, device=device)
    target = torch.nn.functional.pad(previous.to(device, noise.dtype), (0, cfg.max_action_dim - a))
    w = weights.to(device, noise.dtype)
    out = _rtc.guided_sample(
        velocity_fn(policy, prefix, denoise_step), noise, target, w, steps, beta
    )
    return out[..., :a]


def action_dim(policy: Any) -> int:
    """The policy's unpadded action dimension."""
    return int(policy.config.output_features[_features.ACTION].shape[0])
