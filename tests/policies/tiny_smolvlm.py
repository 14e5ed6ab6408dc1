"""Tiny random SmolVLA pieces built offline (a SmolVLM config + a character tokenizer)."""

from pathlib import Path

from vlash.bench.gpu import write_smolvlm


def write_tiny_smolvlm(d) -> None:
    """A 4-layer, width-64 SmolVLM config and processor in directory d (usable as vlm_model_name):
    the same tiny SmolVLM `vlash bench gpu --tiny` builds."""
    write_smolvlm(Path(d), tiny=True)
