"""Tiny random pi0 / pi0.5 policies, built offline (tests only).

LeRobot only knows full-size gemma variants and a full SigLIP; this shrinks them by
patching LeRobot's config lookups for the duration of construction, then re-sizes the
image projector to the tiny width. pi0 and pi0.5 are built by the same code.
"""

from unittest import mock

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from transformers.models.auto import CONFIG_MAPPING


def _tiny_paligemma():
    c = CONFIG_MAPPING["paligemma"]()
    c.vision_config.hidden_size = 32
    c.vision_config.num_hidden_layers = 1
    c.vision_config.num_attention_heads = 2
    c.vision_config.patch_size = 8
    return c


def build_tiny_pi(modeling, config_cls, policy_cls, *, horizon, action_dim, max_state_dim, width):
    """`modeling`: lerobot's modeling_pi0 or modeling_pi05 module; returns the policy in eval."""
    torch.manual_seed(0)
    tiny = modeling.GemmaConfig(
        width=width, depth=1, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=8
    )
    cfg = config_cls(
        chunk_size=horizon,
        n_action_steps=horizon,
        max_state_dim=max_state_dim,
        max_action_dim=action_dim,
        image_resolution=(32, 32),
        dtype="float32",
        device="cpu",
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (3,)),
            "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (action_dim,))},
    )
    mapping = {"paligemma": _tiny_paligemma, "gemma": CONFIG_MAPPING["gemma"]}
    with (
        mock.patch.object(modeling, "get_gemma_config", lambda _v: tiny),
        mock.patch.object(modeling, "CONFIG_MAPPING", mapping),
    ):
        policy = getattr(modeling, policy_cls)(cfg)
    policy.model.paligemma_with_expert.paligemma.model.multi_modal_projector.linear = (
        torch.nn.Linear(32, width)
    )
    return policy.eval()
