"""Tiny random pi0 / pi0.5 / SmolVLA checkpoints with LeRobot's REAL pre/post-processors,
built offline (tests only).

pi0 and pi0.5 tokenize with PaliGemma's tokenizer, which LeRobot's processor factory loads
from the hub by name. Here a tiny character tokenizer is written to a directory; the factory
is run with that name resolved to the directory (construction only), and the saved
processor names the directory, so LeRobot's own `from_pretrained` reloads it for real.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from unittest import mock

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.factory import make_pre_post_processors
from tokenizers import Tokenizer, models, pre_tokenizers
from transformers import AutoTokenizer, PreTrainedTokenizerFast
from transformers.models.auto import CONFIG_MAPPING

from tests.policies.tiny_pi import _tiny_paligemma
from tests.policies.tiny_smolvlm import write_tiny_smolvlm

IMAGE_KEY = "observation.images.top"
WIDTH = 64


def write_tiny_tokenizer(d: Path) -> Path:
    """A character-level tokenizer (pad/unk/bos/eos + printable ASCII + newline) in `d`."""
    specials = ["<pad>", "<unk>", "<bos>", "<eos>"]
    chars = [chr(c) for c in range(32, 127)] + ["\n"]
    vocab = {t: i for i, t in enumerate(specials + chars)}
    tk = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tk.pre_tokenizer = pre_tokenizers.Split("", "isolated")
    PreTrainedTokenizerFast(
        tokenizer_object=tk,
        pad_token="<pad>",
        unk_token="<unk>",
        bos_token="<bos>",
        eos_token="<eos>",
    ).save_pretrained(d)
    return d


def _features(state_dim: int, action_dim: int, image: int) -> dict:
    return dict(
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (state_dim,)),
            IMAGE_KEY: PolicyFeature(FeatureType.VISUAL, (3, image, image)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (action_dim,))},
    )


def build_policy(kind: str, root: Path, *, horizon=4, state_dim=2, action_dim=2, max_dim=8):
    """A tiny random LeRobot policy of `kind` (pi0, pi05, smolvla), in eval mode."""
    torch.manual_seed(0)
    common = dict(
        chunk_size=horizon,
        n_action_steps=horizon,
        max_state_dim=max_dim,
        max_action_dim=max_dim,
        device="cpu",
        **_features(state_dim, action_dim, 32),
    )
    if kind == "smolvla":
        from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
        from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

        vlm = root / "vlm"
        write_tiny_smolvlm(vlm)
        cfg = SmolVLAConfig(
            vlm_model_name=str(vlm),
            load_vlm_weights=False,
            resize_imgs_with_padding=(32, 32),
            num_vlm_layers=4,
            num_steps=3,
            tokenizer_max_length=48,
            **common,
        )
        return SmolVLAPolicy(cfg).eval()
    modeling = _modeling(kind)
    config_cls = getattr(modeling, "PI0Config" if kind == "pi0" else "PI05Config")
    cfg = config_cls(
        image_resolution=(32, 32),
        dtype="float32",
        num_inference_steps=3,
        tokenizer_max_length=64,
        **common,
    )
    with tiny_gemma(kind):
        policy = getattr(modeling, "PI0Policy" if kind == "pi0" else "PI05Policy")(cfg)
    return policy.eval()


def _modeling(kind: str):
    if kind == "pi0":
        from lerobot.policies.pi0 import modeling_pi0

        return modeling_pi0
    if kind == "pi05":
        from lerobot.policies.pi05 import modeling_pi05

        return modeling_pi05
    raise ValueError(kind)


@contextlib.contextmanager
def tiny_gemma(kind: str):
    """While open, LeRobot's pi0 / pi0.5 build the tiny gemma variants (construction and
    LeRobot's own `from_pretrained` alike); a no-op for SmolVLA (its VLM config is a dir)."""
    if kind == "smolvla":
        yield
        return
    modeling = _modeling(kind)
    tiny = modeling.GemmaConfig(
        width=WIDTH, depth=1, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=8
    )
    mapping = {"paligemma": _tiny_paligemma, "gemma": CONFIG_MAPPING["gemma"]}
    base = modeling.PaliGemmaForConditionalGenerationWithPiGemma

    class TinyPaliGemma(base):  # the image projector maps to the tiny width
        def __init__(self, config):
            config.vision_config.projection_dim = config.text_config.hidden_size
            super().__init__(config)

    with (
        mock.patch.object(modeling, "get_gemma_config", lambda _v: tiny),
        mock.patch.object(modeling, "CONFIG_MAPPING", mapping),
        mock.patch.object(modeling, "PaliGemmaForConditionalGenerationWithPiGemma", TinyPaliGemma),
    ):
        yield


def make_processors(policy, stats: dict, tokenizer_dir: Path):
    """LeRobot's own `make_pre_post_processors`, with PaliGemma's tokenizer name resolved to
    `tokenizer_dir` while the steps are built; the tokenizer step then names that directory."""
    load = AutoTokenizer.from_pretrained

    def local(_name, *args, **kwargs):
        return load(str(tokenizer_dir), *args, **kwargs)

    with mock.patch(
        "lerobot.processor.tokenizer_processor.AutoTokenizer.from_pretrained", side_effect=local
    ):
        pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    for step in pre.steps:
        if type(step).__name__ == "TokenizerProcessorStep" and step.tokenizer_name:
            step.tokenizer_name = str(tokenizer_dir)
    return pre, post


def unit_stats(dim: int) -> dict[str, torch.Tensor]:
    """Statistics for every LeRobot normalization mode: mean 0 / std 1, [-1, 1] ranges."""
    z, o = torch.zeros(dim), torch.ones(dim)
    return {"mean": z, "std": o, "min": -o, "max": o, "q01": -o, "q99": o, "q10": -o, "q90": o}


def write_checkpoint(kind: str, root: Path, **kw) -> Path:
    """A tiny LeRobot checkpoint (policy + real processors) in root/<kind>; returns its path."""
    root.mkdir(parents=True, exist_ok=True)
    policy = build_policy(kind, root, **kw)
    state_dim = policy.config.input_features["observation.state"].shape[0]
    action_dim = policy.config.output_features["action"].shape[0]
    stats = {"observation.state": unit_stats(state_dim), "action": unit_stats(action_dim)}
    pre, post = make_processors(policy, stats, write_tiny_tokenizer(root / "tokenizer"))
    out = root / kind
    for obj in (policy, pre, post):
        obj.save_pretrained(out)
    return out
