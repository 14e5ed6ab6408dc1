"""A vlash checkpoint as `vlash serve` serves it: the policy, built once, and the metadata
every client receives in the handshake (what a robot side needs to check its features and
plan: chunk size, action space, RTC support, trained offsets, the feature part of
config.json)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from vlash.policies import pretrained
from vlash.runtime import wire
from vlash.runtime.interfaces import ChunkPolicy, PolicySpec

CONFIG_KEYS = (
    "type",
    "input_features",
    "output_features",
    "action_feature_names",
    "state_dim",
    "action_dim",
    "num_cameras",
    "env_dim",
)
"""The parts of a checkpoint's config.json a client needs to check its robot's features."""


def load(
    path: str,
    *,
    device: str = "cpu",
    num_steps: int | None = None,
    num_threads: int | None = None,
    seed: int | None = None,
) -> tuple[ChunkPolicy, dict[str, Any]]:
    """The policy (built once) and the metadata every client gets in the handshake."""
    if not path:
        raise ValueError("--policy.path is required (a vlash checkpoint)")
    if not pretrained.is_checkpoint(path):
        raise ValueError(
            f"{path}: vlash serve needs a vlash checkpoint (config.json + vlash.json); a "
            "LeRobot dir without vlash.json has no action space to serve"
        )
    threads = num_threads
    if threads is None and device == "cpu":
        threads = max(1, (os.cpu_count() or 2) - 1)
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    d = pretrained.resolve(path)
    meta = pretrained.read_meta(d)
    _, allowed = pretrained.REGISTRY.get(meta.policy_type, (None, ()))
    wanted: dict[str, Any] = {"device": device, "num_steps": num_steps, "seed": seed}
    overrides = {k: v for k, v in wanted.items() if k in allowed and v is not None}
    policy, meta = pretrained.load(d, **overrides)
    return policy, metadata(policy, meta, json.loads((d / "config.json").read_text()), d)


def metadata(policy: ChunkPolicy, meta: Any, config: dict[str, Any], path: Path) -> dict[str, Any]:
    """Handshake metadata: chunk size, action space (names and kinds), RTC support, trained
    offsets, and the feature part of config.json (state / action dims and names, cameras
    and their shapes)."""
    spec = PolicySpec.of(policy)
    return {
        "path": str(path),
        "policy_type": meta.policy_type,
        "horizon": spec.horizon,
        "supports_rtc": spec.supports_rtc,
        "action_space": wire.action_space_to_json(spec.action_space),
        "trained_offsets": [int(o) for o in meta.trained_offsets],
        "config": {k: config[k] for k in CONFIG_KEYS if k in config},
    }
