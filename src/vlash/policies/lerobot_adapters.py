"""LeRobot policies (pi0, pi0.5, SmolVLA) for offset and shared-observation fine-tuning.

Nothing in LeRobot is edited or patched: `Pi0Backbone` calls PI0Pytorch's own prefix/suffix
embedding and its PaliGemma-with-expert transformer, and hands them the packed sequence of
`vlash.policies.packed_flow` (one observation prefix, N offset branches, a boolean block
mask converted to the additive [B, 1, L, L] form LeRobot's eager attention takes, shared
branch position ids). LeRobot's pi0 uses the mirrored flow time (s = 1 - t, velocity
eps - a); the conversion happens here, at the edge.

Loading goes through LeRobot: `PI0Policy.from_pretrained(path_or_repo_id)` and
`make_pre_post_processors` (normalization and tokenization as LeRobot does it).
The trainable module (LeRobot's preprocessor + the packed loss, LoRA) is
`vlash.training.lerobot.LeRobotTrainable`; nothing here imports `vlash.training`.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from vlash.core import features as _features
from vlash.core import images as _images

OBS_LANGUAGE_TOKENS = "observation.language.tokens"
OBS_LANGUAGE_ATTENTION_MASK = "observation.language.attention_mask"


LeRobotModule = Any
"""A LeRobot policy or model module. Typed loosely on purpose: LeRobot's modules are reached
through attributes (`model.embed_prefix`, `config.chunk_size`) that `nn.Module` does not type."""


class Pi0Backbone:
    """`PrefixSuffixBackbone` over LeRobot's PI0Pytorch (``policy.model``)."""

    def __init__(self, model: LeRobotModule):
        self.model = model

    def embed_prefix(
        self, observation: tuple[list[Tensor], list[Tensor], Tensor, Tensor]
    ) -> tuple[Tensor, Tensor]:
        images, img_masks, lang_tokens, lang_masks = observation
        embs, pad_masks, _ = self.model.embed_prefix(images, img_masks, lang_tokens, lang_masks)
        return embs, pad_masks

    def embed_suffix(self, state: Tensor, x_t: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
        from lerobot.policies.common.vla_utils import make_att_2d_masks

        embs, pad_masks, att_masks, _ = self.model.embed_suffix(state, x_t, 1.0 - t)
        intra = make_att_2d_masks(pad_masks[:1], att_masks[:1])[0]
        return embs, intra.bool()

    def _dtype(self) -> torch.dtype:
        lm = self.model.paligemma_with_expert.paligemma.model.language_model
        return lm.layers[0].self_attn.q_proj.weight.dtype

    def transformer(
        self, prefix: Tensor, suffix: Tensor, mask: Tensor, position_ids: Tensor
    ) -> Tensor:
        from lerobot.policies.common.vla_utils import prepare_attention_masks_4d

        dtype = self._dtype()
        if dtype == torch.bfloat16:
            prefix, suffix = prefix.to(dtype), suffix.to(dtype)
        mask_4d = prepare_attention_masks_4d(mask)  # [B, 1, L, L], broadcast over heads
        (_, suffix_out), _ = self.model.paligemma_with_expert.forward(
            attention_mask=mask_4d,
            position_ids=position_ids,
            past_key_values=None,
            inputs_embeds=[prefix, suffix],
            use_cache=False,
            adarms_cond=[None, None],
        )
        return suffix_out

    def velocity(self, suffix_out: Tensor) -> Tensor:
        h = self.model.config.chunk_size
        return -self.model.action_out_proj(suffix_out[:, -h:].to(torch.float32))


class SmolVLABackbone:
    """Packed shared-observation velocity for LeRobot's SmolVLA (``policy.model``).

    SmolVLA keeps the state as the last token of the VLM stream and the actions in the expert
    stream, so a branch's tokens are split across streams::

        VLM stream:    [ images, language | s_0, s_1, ..., s_N-1 ]
        expert stream: [ A_0 | A_1 | ... | A_N-1 ]

    `packing.segment_mask` gives the same rule as the contiguous layout (prefix sees prefix;
    a branch token sees the prefix and its own branch, with SmolVLA's causal levels inside);
    each s_i sits at position P and A_i at P+1.., exactly where a lone example puts them.
    """

    def __init__(self, model: LeRobotModule):
        self.model = model

    def __call__(self, observation: tuple, state: Tensor, x_t: Tensor, t: Tensor) -> Tensor:
        from vlash.core import packing as _packing

        images, img_masks, lang_tokens, lang_masks = observation
        if getattr(self.model, "prefix_length", -1) > 0:
            raise ValueError(
                "packed SmolVLA supports only an unpadded prefix: set config.prefix_length <= 0"
            )
        b, n = state.shape[:2]
        h = x_t.shape[2]
        # a [B, N, S] state embeds as N state tokens after the language (SmolVLA's own code)
        vlm, vlm_valid, _ = self.model.embed_prefix(
            images, img_masks, lang_tokens, lang_masks, state=state
        )
        p = vlm.shape[1] - n
        expert, _, _ = self.model.embed_suffix(x_t.flatten(0, 1), (1.0 - t).flatten(0, 1))
        expert = expert.reshape(b, n * h, -1)
        dev = vlm.device
        branch = torch.arange(n, device=dev)
        segments = torch.cat(
            [torch.full((p,), -1, device=dev), branch, branch.repeat_interleave(h)]
        )
        levels = torch.cat(
            [torch.zeros(p, dtype=torch.long, device=dev), torch.ones(n, dtype=torch.long, device=dev),
             (2 + torch.arange(h, device=dev)).repeat(n)]
        )  # fmt: skip
        valid = torch.cat(
            [vlm_valid.bool(), torch.ones(b, n * h, dtype=torch.bool, device=dev)], dim=1
        )
        mask = _packing.segment_mask(segments, levels, valid)
        start = vlm_valid[:, :p].long().sum(dim=1, keepdim=True)
        prefix_pos = (vlm_valid[:, :p].long().cumsum(dim=1) - 1).clamp_min(0)
        pos = torch.cat(
            [
                prefix_pos,
                start.expand(b, n),
                start + 1 + torch.arange(h, device=dev).repeat(n)[None],
            ],
            dim=1,
        )
        (_, out), _ = self.model.vlm_with_expert.forward(
            attention_mask=mask,
            position_ids=pos,
            past_key_values=None,
            inputs_embeds=[vlm, expert],
            use_cache=False,
        )
        v = -self.model.action_out_proj(out.to(torch.float32))
        return v.reshape(b, n, h, -1)


class Pi05Backbone:
    """Packed shared-observation velocity for LeRobot's pi0.5 (``policy.model``).

    pi0.5 conditions its action expert on the flow time through adaRMS norms, one condition
    per sequence, so the N branches cannot share one packed sequence with their own times.
    Instead the prefix is encoded once (its keys/values cached, with gradients), and the
    branches are folded into the batch, each attending [cached prefix | itself]: the same
    attention as the block mask, computed without the masked blocks.

    pi0.5 writes the state into the prompt; the prompt (tokenized by LeRobot's processor) is
    the shared observation and carries s_t. The offset state s_t+d reaches the expert through
    the authors' optional zero-initialized state projection, added to the adaRMS condition
    (zero at initialization, so the pretrained model's outputs are unchanged).
    """

    def __init__(self, model: LeRobotModule, state_projection: nn.Linear | None = None):
        self.model = model
        self.state_projection = state_projection

    def __call__(self, observation: tuple, state: Tensor, x_t: Tensor, t: Tensor) -> Tensor:
        from lerobot.policies.common.vla_utils import make_att_2d_masks, prepare_attention_masks_4d
        from transformers import DynamicCache

        images, img_masks, tokens, masks = observation
        b, n, h = state.shape[0], state.shape[1], x_t.shape[2]
        pwe = self.model.paligemma_with_expert
        prefix, p_valid, p_att = self.model.embed_prefix(images, img_masks, tokens, masks)
        p_pos = torch.cumsum(p_valid, dim=1) - 1
        _, cache = pwe.forward(
            attention_mask=prepare_attention_masks_4d(make_att_2d_masks(p_valid, p_att)),
            position_ids=p_pos,
            past_key_values=None,
            inputs_embeds=[prefix, None],
            use_cache=True,
        )
        cache = DynamicCache(
            tuple(
                (k.repeat_interleave(n, dim=0), v.repeat_interleave(n, dim=0), sw)
                for k, v, sw in cache
            )
        )
        suffix, s_valid, s_att, cond = self.model.embed_suffix(
            x_t.flatten(0, 1), (1.0 - t).flatten(0, 1)
        )
        if self.state_projection is not None:
            cond = cond + self.state_projection(state.flatten(0, 1).to(cond.dtype))
        pv = p_valid.repeat_interleave(n, dim=0)
        mask = torch.cat(
            [pv[:, None, :].expand(-1, h, -1), make_att_2d_masks(s_valid, s_att)], dim=2
        )
        pos = pv.sum(dim=-1, keepdim=True) + torch.cumsum(s_valid, dim=1) - 1
        (_, out), _ = pwe.forward(
            attention_mask=prepare_attention_masks_4d(mask),
            position_ids=pos,
            past_key_values=cache,
            inputs_embeds=[None, suffix.to(prefix.dtype)],
            use_cache=False,
            adarms_cond=[None, cond],
        )
        v = -self.model.action_out_proj(out[:, -h:].to(torch.float32))
        return v.reshape(b, n, h, -1)


def zero_state_projection(policy: LeRobotModule) -> nn.Linear:
    """The optional pi0.5 state projection: max_state_dim -> expert width, zero-initialized."""
    width = policy.model.action_in_proj.out_features
    proj = nn.Linear(policy.config.max_state_dim, width)
    nn.init.zeros_(proj.weight)
    nn.init.zeros_(proj.bias)
    return proj


_POLICY_CLASSES = {
    "pi0": ("lerobot.policies.pi0.modeling_pi0", "PI0Policy"),
    "smolvla": ("lerobot.policies.smolvla.modeling_smolvla", "SmolVLAPolicy"),
    "pi05": ("lerobot.policies.pi05.modeling_pi05", "PI05Policy"),
}


def load_policy(
    policy_type: str, pretrained_path: str, dataset_stats: dict | None = None
) -> tuple[nn.Module, Any, Any]:
    """Policy + pre/post-processors through LeRobot's own loading code (local dir or hub id)."""
    import importlib

    from lerobot.policies.factory import make_pre_post_processors

    if policy_type not in _POLICY_CLASSES:
        raise ValueError(
            f"policy type {policy_type!r} has no vlash adapter; available: {sorted(_POLICY_CLASSES)}"
        )
    module, name = _POLICY_CLASSES[policy_type]
    cls = getattr(importlib.import_module(module), name)
    policy = cls.from_pretrained(pretrained_path)
    overrides = {"normalizer_processor": {"stats": dataset_stats}} if dataset_stats else {}
    pre, post = make_pre_post_processors(
        policy.config, pretrained_path=pretrained_path, preprocessor_overrides=overrides
    )
    return policy, pre, post



class LeRobotChunkPolicy:
    """`ChunkPolicy` around a LeRobot policy for the engine: LeRobot's preprocessor, its
    `predict_action_chunk`, and its postprocessor (unnormalization). The engine decides which
    state (current or rolled forward) is under ``observation.state``. No RTC here: LeRobot's
    RTC skips the real VJP (see the project notes), so `supports_rtc` is False."""

    def __init__(
        self, policy: LeRobotModule, preprocessor: Any, postprocessor: Any, action_space: Any
    ):
        self.policy = policy.eval()
        self.preprocessor, self.postprocessor = preprocessor, postprocessor
        self._action_space = action_space

    @property
    def horizon(self) -> int:
        return int(self.policy.config.chunk_size)

    @property
    def action_space(self) -> Any:
        return self._action_space

    @property
    def supports_rtc(self) -> bool:
        return False

    def infer(self, observation: Any, rtc: Any = None) -> Any:
        import numpy as np

        if rtc is not None:
            raise ValueError("LeRobotChunkPolicy does not run RTC guidance (supports_rtc is False)")
        batch: dict[str, Any] = {}
        for key, value in observation.items():
            if key == _features.TASK:
                batch[key] = [value] if isinstance(value, str) else list(value)
                continue
            if key.startswith(_features.IMAGES_PREFIX):
                batch[key] = _images.to_float_images(value)
            else:
                batch[key] = torch.as_tensor(np.asarray(value)).float()
        if _features.TASK in batch and len(batch[_features.TASK]) == 1:
            batch[_features.TASK] = batch[_features.TASK] * int(batch[_features.STATE].shape[0])
        with torch.no_grad():
            chunk = self.policy.predict_action_chunk(self.preprocessor(batch))
            chunk = self.postprocessor(chunk)
        return torch.as_tensor(chunk).float().cpu().numpy().astype(np.float64)
