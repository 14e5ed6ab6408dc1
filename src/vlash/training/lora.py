"""LoRA through PEFT. Adapters are applied exactly once, when the module is built; resuming
loads the adapted weights into that module (never re-wrapping), and exports save both the
PEFT adapters and the merged weights next to them."""

from __future__ import annotations

import copy
import sys
from pathlib import Path
from typing import Any

from torch import nn

from vlash.training.config import LoRAConfig


def apply_lora(model: nn.Module, cfg: LoRAConfig) -> nn.Module:
    from peft import LoraConfig as PeftLoraConfig
    from peft import PeftModel, get_peft_model

    if isinstance(model, PeftModel) or any("lora_A" in n for n, _ in model.named_modules()):
        raise RuntimeError("LoRA adapters are already applied to this model")
    peft_cfg = PeftLoraConfig(
        r=cfg.r,
        lora_alpha=cfg.alpha,
        lora_dropout=cfg.dropout,
        target_modules=list(cfg.target_modules),
        modules_to_save=list(cfg.modules_to_save) or None,
    )
    return get_peft_model(model, peft_cfg)


def is_lora(model: nn.Module) -> bool:
    peft = sys.modules.get("peft")  # never imported -> no adapters (and no slow import here)
    return peft is not None and isinstance(model, peft.PeftModel)


def merged_copy(model: Any) -> Any:
    """A copy of the base model with the adapters merged in (the training model is untouched)."""
    return copy.deepcopy(model).merge_and_unload() if is_lora(model) else model


def save_adapters(model: Any, directory: Path) -> None:
    model.save_pretrained(str(directory))
