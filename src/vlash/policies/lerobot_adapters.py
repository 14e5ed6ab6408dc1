"""LeRobot policies for the engine (every type with `predict_action_chunk`) and the packed
backbones of pi0, pi0.5 and SmolVLA for shared-observation fine-tuning.

Nothing in LeRobot is edited or patched: `Pi0Backbone` calls PI0Pytorch's own prefix/suffix
embedding and its PaliGemma-with-expert transformer, and hands them the packed sequence of
`vlash.policies.packed_flow` (one observation prefix, N offset branches, a boolean block
mask converted to the additive [B, 1, L, L] form LeRobot's eager attention takes, shared
branch position ids). LeRobot's pi0 uses the mirrored flow time (s = 1 - t, velocity
eps - a); the conversion happens here, at the edge.

Loading goes through LeRobot for any registered type: its policy class from LeRobot's own
registry (`get_policy_class`), `from_pretrained(path_or_repo_id)` and
`make_pre_post_processors` (normalization and tokenization as LeRobot does it).
The trainable modules (LeRobot's preprocessor + the packed loss or the policy's own loss,
LoRA) are in `vlash.training.lerobot`; nothing here imports `vlash.training`.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from vlash.core import features as _features
from vlash.core import images as _images
from vlash.core import rtc as _rtc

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


PACKED_TYPES = ("pi0", "pi05", "smolvla")
"""LeRobot policy types with a shared-observation backbone here (one observation prefix, N
offset branches): `Pi0Backbone`, `Pi05Backbone`, `SmolVLABackbone`. Every other type trains
one offset per sample through its own forward/loss (`vlash.training.lerobot`)."""


def policy_class(policy_type: str) -> type:
    """LeRobot's policy class for a registered config type (act, diffusion, pi0, groot, ...),
    through LeRobot's own registry (`lerobot.policies.factory.get_policy_class`)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    if policy_type not in PreTrainedConfig.get_known_choices():
        # a plugin's type (lerobot_policy_*, vlash_pi05 included): registered on first need
        from lerobot.utils.import_utils import register_third_party_plugins

        register_third_party_plugins()
    known = sorted(PreTrainedConfig.get_known_choices())
    if policy_type not in known:
        raise ValueError(f"{policy_type!r} is not a LeRobot policy type; LeRobot knows {known}")
    return get_policy_class(policy_type)


def _stats_of(pipeline: Any) -> dict[str, Any]:
    for step in getattr(pipeline, "steps", ()):
        if type(step).__name__ in ("NormalizerProcessorStep", "UnnormalizerProcessorStep"):
            return dict(getattr(step, "stats", None) or {})
    return {}


def saved_type(pretrained_path: str | Any) -> str | None:
    """The LeRobot type a local checkpoint's config.json names; None for a hub id."""
    import json
    from pathlib import Path

    config = Path(pretrained_path) / "config.json"
    return json.loads(config.read_text()).get("type") if config.is_file() else None


def _check_saved_type(policy_type: str, pretrained_path: str) -> None:
    """A local checkpoint of another LeRobot type is refused: LeRobot's pi0.5 loader, given
    a dir whose weights it cannot load strictly, prints a warning and returns a policy with
    random weights."""
    saved = saved_type(pretrained_path)
    if saved is not None and saved != policy_type:
        hint = (
            " (pi0.5 with vlash's state projection: load it with vlash.policies.pretrained.load "
            "or LeRobot's get_policy_class('vlash_pi05'); fine-tuning from one is not supported)"
            if saved == "vlash_pi05"
            else ""
        )
        raise ValueError(f"{pretrained_path} holds a {saved!r} policy, not {policy_type!r}{hint}")


def load_policy(
    policy_type: str, pretrained_path: str, dataset_stats: dict | None = None
) -> tuple[nn.Module, Any, Any]:
    """Policy + pre/post-processors through LeRobot's own loading code (local dir or hub id),
    for any LeRobot policy type. `dataset_stats` (fine-tuning on another dataset) replace the
    checkpoint's statistics of the same keys (state, action) in both the preprocessor's
    normalizer and the postprocessor's unnormalizer; the checkpoint's other statistics
    (images, environment state) are kept."""
    from lerobot.policies.factory import make_pre_post_processors

    _check_saved_type(policy_type, pretrained_path)
    cls: Any = policy_class(policy_type)
    policy = cls.from_pretrained(pretrained_path)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=pretrained_path)
    if dataset_stats:
        stats = {**_stats_of(pre), **dataset_stats}
        pre, post = make_pre_post_processors(
            policy.config,
            pretrained_path=pretrained_path,
            preprocessor_overrides={"normalizer_processor": {"stats": stats}},
            postprocessor_overrides={"unnormalizer_processor": {"stats": stats}},
        )
    return policy, pre, post


def takes_state(config: Any) -> bool:
    """The policy reads a robot state input (``observation.state``): what VLASH conditions on."""
    return getattr(config, "robot_state_feature", None) is not None


def chunk_length(config: Any) -> int:
    """How many actions LeRobot's `predict_action_chunk` returns: ``chunk_size`` where the
    config has one (ACT, pi0, pi0.5, SmolVLA, GR00T, X-VLA, pi0-FAST), else ``n_action_steps``
    (diffusion-style configs, whose chunk is cut to n_action_steps from the current step)."""
    size = getattr(config, "chunk_size", None)
    if size is None:
        size = getattr(config, "n_action_steps", None)
    if size is None:
        raise ValueError(
            f"{type(config).__name__} has neither chunk_size nor n_action_steps: not a chunk policy"
        )
    return int(size)


TIME_AXIS_TYPES = frozenset({"diffusion", "vqbet", "multi_task_dit"})
"""LeRobot config types whose `predict_action_chunk` reads observations with a time axis
[B, n_obs_steps, ...] (their n_obs_steps history), even at n_obs_steps = 1."""


def history_length(config: Any) -> int:
    """Observation frames the policy stacks along a time axis (its n_obs_steps); 0: the
    policy reads one frame without a time axis."""
    if getattr(config, "type", None) not in TIME_AXIS_TYPES:
        return 0
    return int(getattr(config, "n_obs_steps", 1))


def stack_history(batch: dict[str, Any], config: Any) -> dict[str, Any]:
    """For a policy that reads an observation history (diffusion's n_obs_steps), every
    observation tensor repeated along a new time dim 1, as LeRobot fills its own queue at an
    episode's first step: the engine observes once per inference, not once per tick."""
    n = history_length(config)
    if n == 0:
        return batch
    out = dict(batch)
    for key, value in batch.items():
        if key.startswith("observation.") and isinstance(value, Tensor) and value.dim() >= 2:
            if key.startswith("observation.language"):
                continue
            out[key] = value.unsqueeze(1).expand(value.shape[0], n, *value.shape[1:])
    return out


STATE_PROJECTION_FILE = "vlash_state_projection.safetensors"
"""pi0.5's state projection, written beside LeRobot's checkpoint files by the vlash trainer."""

OBSERVED_STATE = _features.OBSERVED_STATE
"""For pi0.5 with a state projection: the state measured with the images (the prompt carries
it, as in training), while ``observation.state`` is the one the engine conditions on (rolled
forward); without it the prompt carries ``observation.state``."""


def processor_step(pipeline: Any, name: str) -> Any:
    """The first step of a LeRobot processor pipeline whose class is named `name`."""
    for step in getattr(pipeline, "steps", ()):
        if type(step).__name__ == name:
            return step
    raise ValueError(
        f"the processor has no {name}; its steps: "
        f"{[type(s).__name__ for s in getattr(pipeline, 'steps', ())]}"
    )


def _check_no_relative_actions(pipeline: Any) -> None:
    for step in getattr(pipeline, "steps", ()):
        if type(step).__name__ == "RelativeActionsProcessorStep" and getattr(
            step, "enabled", False
        ):
            raise ValueError(
                "LeRobot relative actions (use_relative_actions) are not supported here: the "
                "offset branch states and RTC's previous chunk would need LeRobot's relative "
                "transform per branch"
            )


def normalize_state(preprocessor: Any, state: Tensor) -> Tensor:
    """`state` [..., S] through the normalizer step of LeRobot's preprocessor (its own math,
    its own statistics and mode: mean/std, min/max, quantiles)."""
    from lerobot.lerobot_types import TransitionKey
    from lerobot.processor.converters import create_transition

    step = processor_step(preprocessor, "NormalizerProcessorStep")
    lead = state.shape[:-1]
    out = step(create_transition(observation={_features.STATE: state.reshape(-1, state.shape[-1])}))
    return out[TransitionKey.OBSERVATION][_features.STATE].reshape(*lead, -1)


def normalize_action(preprocessor: Any, action: Tensor) -> Tensor:
    """Robot-space actions [..., A] -> the model's normalized space, with the normalizer step
    of LeRobot's preprocessor (the inverse of its postprocessor's unnormalizer)."""
    from lerobot.lerobot_types import TransitionKey
    from lerobot.processor.converters import create_transition

    _check_no_relative_actions(preprocessor)
    step = processor_step(preprocessor, "NormalizerProcessorStep")
    return step(create_transition(action=action))[TransitionKey.ACTION]


def load_state_projection(directory: str | Any, policy: LeRobotModule) -> nn.Linear | None:
    """pi0.5's exported state projection (`STATE_PROJECTION_FILE`), or None when absent."""
    from pathlib import Path

    file = Path(directory) / STATE_PROJECTION_FILE
    if not file.is_file():
        return None
    import safetensors.torch

    proj = zero_state_projection(policy)
    proj.load_state_dict(safetensors.torch.load_file(str(file)))
    return proj.to(next(policy.parameters()).device).eval()


class LeRobotChunkPolicy:
    """`ChunkPolicy` around any LeRobot policy with `predict_action_chunk` (ACT, diffusion,
    pi0, pi0.5, pi0-FAST, SmolVLA, GR00T, X-VLA, ...) for the engine: LeRobot's preprocessor,
    a chunk, LeRobot's postprocessor (unnormalization). The engine decides which state
    (current or rolled forward) is under ``observation.state``.

    Plain inference is LeRobot's `predict_action_chunk` (the chunk length: `chunk_length`; a
    policy that reads an observation history gets the frame repeated, `stack_history`). For
    the flow policies with an exact-RTC path (pi0, pi0.5, SmolVLA: `lerobot_rtc.policy_kind`)
    two things run vlash's own sampling loop over LeRobot's prefix cache and denoiser
    (`vlash.policies.lerobot_rtc.sample_chunk`): RTC (`RTCGuidance`: the real VJP through the
    denoiser, with `rtc_config`'s soft or hard mask; the previous chunk is normalized with
    LeRobot's preprocessor and zero-padded to max_action_dim), and pi0.5's `state_projection`
    (added to the adaRMS condition, as in training). `supports_rtc` is False for the others.
    `infer(..., noise=)` fixes the initial noise [B, H, max_action_dim] (policies whose
    predict_action_chunk takes noise)."""

    def __init__(
        self,
        policy: LeRobotModule,
        preprocessor: Any,
        postprocessor: Any,
        action_space: Any,
        *,
        state_projection: nn.Module | None = None,
        rtc_config: Any = None,
    ):
        from vlash.policies import lerobot_rtc as _lrtc

        if preprocessor is None or postprocessor is None:
            raise ValueError("LeRobotChunkPolicy needs LeRobot's pre- and postprocessor")
        self.policy = policy.eval()
        self.preprocessor, self.postprocessor = preprocessor, postprocessor
        self._action_space = action_space
        try:
            self._kind: Any = _lrtc.policy_kind(policy)
        except ValueError:
            self._kind = None  # no exact-RTC path: plain predict_action_chunk only
        if state_projection is not None and self._kind != "pi05":
            raise ValueError(f"a state projection is for pi0.5 only, not {type(policy).__name__}")
        import inspect

        params = inspect.signature(policy.predict_action_chunk).parameters.values()
        self._takes_noise = any(
            p.name == "noise" or p.kind is inspect.Parameter.VAR_KEYWORD for p in params
        )  # pi0 / pi0.5 / SmolVLA take it through **kwargs
        self._horizon = chunk_length(policy.config)
        self.state_projection = state_projection
        self.rtc_config = rtc_config if rtc_config is not None else _lrtc.ExactRTCConfig()

    @property
    def horizon(self) -> int:
        return self._horizon

    @property
    def action_space(self) -> Any:
        return self._action_space

    @property
    def supports_rtc(self) -> bool:
        """Exact RTC (guided sampling through the denoiser): pi0, pi0.5 and SmolVLA."""
        return self._kind is not None

    def _raw_batch(self, observation: Any) -> dict[str, Any]:
        import numpy as np

        batch: dict[str, Any] = {}
        for key, value in observation.items():
            if key == _features.TASK:
                batch[key] = [value] if isinstance(value, str) else list(value)
            elif key.startswith(_features.IMAGES_PREFIX):
                batch[key] = _images.to_float_images(value)
            else:
                batch[key] = torch.as_tensor(np.asarray(value)).float()
        if _features.TASK in batch and len(batch[_features.TASK]) == 1:
            batch[_features.TASK] = batch[_features.TASK] * int(batch[_features.STATE].shape[0])
        return batch

    def preprocess(self, observation: Any) -> tuple[dict[str, Any], Tensor | None]:
        """LeRobot's preprocessor on `observation`; with a pi0.5 state projection also the
        adaRMS offset [B, width] of the (normalized, padded) conditioning state."""
        batch = self._raw_batch(observation)
        observed = batch.pop(OBSERVED_STATE, None)
        state = batch[_features.STATE]
        if observed is not None and self.state_projection is not None:
            batch[_features.STATE] = observed  # the prompt carries the measured state
        processed = self.preprocessor(batch)
        if self.state_projection is None:
            return processed, None
        cfg = self.policy.config
        device = processed[OBS_LANGUAGE_TOKENS].device
        norm = normalize_state(self.preprocessor, state.to(device))
        norm = torch.nn.functional.pad(norm, (0, cfg.max_state_dim - norm.shape[-1]))
        proj = self.state_projection
        weight = next(proj.parameters())
        return processed, proj(norm.to(weight.device, weight.dtype))

    def sample(self, observation: Any, rtc: Any = None, *, noise: Tensor | None = None) -> Tensor:
        """The chunk [B, H, A] in the model's normalized space (before postprocessing)."""
        with torch.no_grad():
            processed, offset = self.preprocess(observation)
        return self._sample_processed(processed, offset, rtc, noise)

    @torch.no_grad()
    def _sample_processed(
        self, processed: dict[str, Any], offset: Tensor | None, rtc: Any, noise: Tensor | None
    ) -> Tensor:
        from vlash.policies import lerobot_rtc as _lrtc

        if rtc is None and offset is None:
            return self._predict(processed, noise)
        if self._kind is None:
            raise ValueError(
                f"{type(self.policy).__name__} has no exact-RTC path in vlash (pi0, pi0.5 and "
                "SmolVLA have one): run it without rtc"
            )
        a = _lrtc.action_dim(self.policy)
        if getattr(self.policy.config, "adapt_to_pi_aloha", False):
            raise ValueError("vlash's sampling loop does not support SmolVLA adapt_to_pi_aloha")
        cfg = self.rtc_config
        previous = weights = None
        if rtc is not None:
            prev = torch.as_tensor(rtc.prev_actions, dtype=torch.float32)
            previous = normalize_action(self.preprocessor, prev)
            weights = torch.as_tensor(
                _rtc.mask_weights(
                    cfg.mask, self.horizon, rtc.delay, rtc.execution_horizon, rtc.num_valid
                ),
                dtype=torch.float32,
            )
        out = _lrtc.sample_chunk(
            self.policy,
            processed,
            noise=noise,
            num_steps=cfg.num_steps,
            previous=previous,
            weights=weights,
            beta=cfg.beta,
            cond_offset=offset,
        )
        return out[..., :a]

    def _predict(self, processed: dict[str, Any], noise: Tensor | None) -> Tensor:
        """LeRobot's predict_action_chunk on a preprocessed batch -> [B, H, A]."""
        batch = stack_history(processed, self.policy.config)
        if hasattr(self.policy, "reset"):
            self.policy.reset()  # no queue state carried between the engine's calls
        if noise is None:
            chunk = self.policy.predict_action_chunk(batch)
        elif self._takes_noise:
            chunk = self.policy.predict_action_chunk(batch, noise=noise)
        else:
            raise ValueError(f"{type(self.policy).__name__}.predict_action_chunk takes no noise")
        if chunk.dim() == 2:
            chunk = chunk[None]
        if chunk.shape[1] < self.horizon:
            raise ValueError(
                f"{type(self.policy).__name__} returned {chunk.shape[1]} actions, its config "
                f"says {self.horizon} (chunk_length)"
            )
        return chunk[:, : self.horizon]

    def infer(self, observation: Any, rtc: Any = None, *, noise: Tensor | None = None) -> Any:
        return self.infer_staged(observation, rtc, noise=noise)[0]

    def infer_staged(
        self, observation: Any, rtc: Any = None, *, noise: Tensor | None = None
    ) -> tuple[Any, dict[str, float]]:
        """`infer`, and the seconds spent in LeRobot's preprocessor, the model, and the
        postprocessor (`vlash.runtime.interfaces.StagedChunkPolicy`)."""
        import time

        import numpy as np

        t0 = time.perf_counter()
        with torch.no_grad():
            processed, offset = self.preprocess(observation)
        t1 = time.perf_counter()
        normalized = self._sample_processed(processed, offset, rtc, noise)
        t2 = time.perf_counter()
        chunk = self.postprocessor(normalized)
        out = torch.as_tensor(chunk).float().cpu().numpy().astype(np.float64)
        t3 = time.perf_counter()
        return out, {"preprocess": t1 - t0, "inference": t2 - t1, "postprocess": t3 - t2}
