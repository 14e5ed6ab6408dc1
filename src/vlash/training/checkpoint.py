"""Checkpoints that survive kill -9: each is written to a temporary folder and renamed into
place, and `latest` names the newest complete one.

    <output_dir>/checkpoints/000400/
        training/model.safetensors     trainable module (LoRA: the adapted model, adapters once)
        training/optimizer.pt          optimizer and scheduler state
        training/state.json            step, epoch position, world size
        pretrained/                    the exported policy (merged weights, config, stats)
        pretrained/adapter/            LoRA adapters (PEFT format), when LoRA is on
        train_config.yaml
    <output_dir>/checkpoints/latest    "000400"
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import safetensors.torch
import torch


def checkpoints_dir(output_dir: str | Path) -> Path:
    return Path(output_dir) / "checkpoints"


def latest_checkpoint(output_dir: str | Path) -> Path | None:
    root = checkpoints_dir(output_dir)
    marker = root / "latest"
    if not marker.exists():
        return None
    path = root / marker.read_text().strip()
    return path if (path / "training" / "state.json").exists() else None


def save_checkpoint(
    output_dir: str | Path,
    step: int,
    module: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    state: dict[str, Any],
    config_yaml: str,
    export: Callable[[Path], None],
) -> Path:
    root = checkpoints_dir(output_dir)
    name = f"{step:06d}"
    tmp = root / f".{name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "training").mkdir(parents=True)
    weights = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    safetensors.torch.save_file(weights, str(tmp / "training" / "model.safetensors"))
    torch.save(
        {"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict()},
        tmp / "training" / "optimizer.pt",
    )
    (tmp / "training" / "state.json").write_text(json.dumps({"step": step, **state}, indent=2))
    (tmp / "train_config.yaml").write_text(config_yaml)
    export(tmp / "pretrained")
    final = root / name
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    marker_tmp = root / ".latest.tmp"
    marker_tmp.write_text(name)
    os.replace(marker_tmp, root / "latest")
    return final


def load_checkpoint(
    path: Path, module: torch.nn.Module, optimizer: torch.optim.Optimizer, scheduler: Any
) -> dict[str, Any]:
    """Load weights into an already-built (and, with LoRA, already-adapted) module."""
    weights = safetensors.torch.load_file(str(path / "training" / "model.safetensors"))
    missing, unexpected = module.load_state_dict(weights, strict=False)
    if unexpected or missing:
        raise RuntimeError(
            f"checkpoint {path} does not match the model: missing {missing[:5]}, unexpected {unexpected[:5]}"
        )
    opt = torch.load(path / "training" / "optimizer.pt", weights_only=False)
    optimizer.load_state_dict(opt["optimizer"])
    scheduler.load_state_dict(opt["scheduler"])
    return json.loads((path / "training" / "state.json").read_text())
