"""A SmolVLM backbone directory (config + processor with a character tokenizer) written
offline, for LeRobot SmolVLA policies whose `vlm_model_name` cannot be fetched from the hub.

SmolVLA builds its VLM from `AutoConfig.from_pretrained(vlm_model_name)` (random weights when
`load_vlm_weights=False`) and LeRobot's tokenizer step loads `AutoTokenizer.from_pretrained`
of the same name, so a directory with a `SmolVLMConfig`, an image processor and a tokenizer
is all a from-scratch SmolVLA needs. Shapes are explicit (`SmolVLMShape`): the published
SmolVLM2-500M ones (`SMOLVLM2_500M`, latency work), a tiny one (tests) and any other.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SPECIAL_TOKENS = (
    "<pad>",
    "<unk>",
    "<fake_token_around_image>",
    "<image>",
    "<global-img>",
    "<end_of_utterance>",
)


@dataclass(frozen=True)
class SmolVLMShape:
    """The text model (a llama) and vision tower (SigLIP) sizes of a SmolVLM.
    vocab_size None: the character tokenizer's own vocabulary (`SPECIAL_TOKENS` + printable
    ASCII); a larger one only pads the embedding table (the published model's 49,280)."""

    hidden_size: int
    intermediate_size: int
    num_hidden_layers: int
    num_attention_heads: int
    num_key_value_heads: int
    head_dim: int
    vision_hidden_size: int
    vision_intermediate_size: int
    vision_layers: int
    vision_heads: int
    patch_size: int
    image_size: int
    scale_factor: int
    """Pixel-shuffle factor: each image becomes (image_size / patch_size / scale_factor)^2
    tokens."""
    vocab_size: int | None = None
    rope_theta: float = 10000.0
    max_position_embeddings: int = 2048
    rms_norm_eps: float = 1e-6

    @property
    def image_tokens(self) -> int:
        side = self.image_size // self.patch_size
        if side % self.scale_factor:
            raise ValueError(
                f"{side} patches per side is not divisible by scale_factor {self.scale_factor}"
            )
        return (side // self.scale_factor) ** 2


TINY = SmolVLMShape(
    hidden_size=64, intermediate_size=128, num_hidden_layers=4, num_attention_heads=4,
    num_key_value_heads=2, head_dim=16, vision_hidden_size=32, vision_intermediate_size=64,
    vision_layers=1, vision_heads=2, patch_size=8, image_size=32, scale_factor=2,
)  # fmt: skip
"""4 text layers of width 64, a 1-layer width-32 vision tower at 32 px: unit tests."""

SMOLVLM2_500M = SmolVLMShape(
    hidden_size=960, intermediate_size=2560, num_hidden_layers=32, num_attention_heads=15,
    num_key_value_heads=5, head_dim=64, vision_hidden_size=768, vision_intermediate_size=3072,
    vision_layers=12, vision_heads=12, patch_size=16, image_size=512, scale_factor=4,
    vocab_size=49280, rope_theta=100000.0, max_position_embeddings=8192, rms_norm_eps=1e-5,
)  # fmt: skip
"""The published SmolVLM2-500M-Video-Instruct shapes (weights are not part of this)."""


def character_vocab() -> dict[str, int]:
    return {t: i for i, t in enumerate([*SPECIAL_TOKENS, *(chr(c) for c in range(32, 127))])}


def write_smolvlm(directory: str | Path, shape: SmolVLMShape) -> Path:
    """`directory` with a SmolVLM config of `shape` and its processor (a character-level
    tokenizer, no resizing or image splitting): usable as SmolVLA's `vlm_model_name`."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast, SmolVLMConfig
    from transformers.models.smolvlm import (  # type: ignore[attr-defined]
        SmolVLMImageProcessor,
        SmolVLMProcessor,
        SmolVLMVideoProcessor,
    )

    d = Path(directory)
    vocab = character_vocab()
    tk = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tk.pre_tokenizer = pre_tokenizers.Split("", "isolated")
    tok = PreTrainedTokenizerFast(
        tokenizer_object=tk,
        pad_token="<pad>",
        unk_token="<unk>",
        extra_special_tokens={
            "fake_image_token": "<fake_token_around_image>",
            "image_token": "<image>",
            "global_image_token": "<global-img>",
            "end_of_utterance_token": "<end_of_utterance>",
        },
    )
    s = shape
    text = dict(
        model_type="llama", hidden_size=s.hidden_size, intermediate_size=s.intermediate_size,
        num_hidden_layers=s.num_hidden_layers, num_attention_heads=s.num_attention_heads,
        num_key_value_heads=s.num_key_value_heads, head_dim=s.head_dim,
        vocab_size=s.vocab_size or len(vocab), rope_theta=s.rope_theta,
        max_position_embeddings=s.max_position_embeddings, rms_norm_eps=s.rms_norm_eps,
    )  # fmt: skip
    vision = dict(
        hidden_size=s.vision_hidden_size, intermediate_size=s.vision_intermediate_size,
        num_hidden_layers=s.vision_layers, num_attention_heads=s.vision_heads,
        patch_size=s.patch_size, image_size=s.image_size,
    )  # fmt: skip
    SmolVLMConfig(  # type: ignore[call-arg]
        text_config=text,
        vision_config=vision,
        scale_factor=s.scale_factor,
        image_token_id=vocab["<image>"],
    ).save_pretrained(d)
    ip = SmolVLMImageProcessor(
        do_resize=False, do_image_splitting=False, max_image_size={"longest_edge": s.image_size}
    )
    SmolVLMProcessor(
        image_processor=ip,
        tokenizer=tok,
        video_processor=SmolVLMVideoProcessor(),
        image_seq_len=s.image_tokens,
    ).save_pretrained(d)
    return d
