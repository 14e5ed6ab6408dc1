"""``--policy.path`` -> what `vlash run` needs: the policy's features, action space and
trained offsets (read from the checkpoint without loading weights), and a picklable
factory that builds the policy once (in this process, or in the inference process).

Accepted paths: a vlash checkpoint (a `vlash train` output dir, a step dir or a
pretrained_model dir with vlash.json: small_vla, flow_mixer, or a LeRobot type), or a
LeRobot pretrained dir / hub id without vlash.json (loaded with LeRobot's own
`from_pretrained` and processors; its actions are taken as absolute joint targets, each
driving the robot state feature of the same name).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vlash.core.action_space import ActionSpace
from vlash.policies import pretrained
from vlash.policies.features import PolicyFeatures, policy_features, read_config

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PolicySource:
    """A resolved ``--policy.path``: what is known before any weight is loaded."""

    path: str
    """The pretrained_model dir (or the hub id) the policy is built from."""
    policy_type: str
    features: PolicyFeatures
    action_space: ActionSpace | None
    """From vlash.json; None for a LeRobot dir without one (then the robot's default)."""
    trained_offsets: tuple[int, ...] | None
    """The offsets the checkpoint was fine-tuned with (vlash.json); None: unknown."""
    vlash_checkpoint: bool


def resolve_source(path: str) -> PolicySource:
    """Read a checkpoint's config.json (and vlash.json) without loading its weights."""
    if not path:
        raise ValueError("--policy.path is required (a vlash or LeRobot checkpoint)")
    if pretrained.is_checkpoint(path):
        d = pretrained.resolve(path)
        meta = pretrained.read_meta(d)
        return PolicySource(
            str(d),
            meta.policy_type,
            policy_features(read_config(d)),
            meta.action_space,
            tuple(meta.trained_offsets),
            True,
        )
    p = Path(path)
    if p.is_dir():
        if not (p / "config.json").is_file():
            raise FileNotFoundError(
                f"{p} is neither a vlash checkpoint (config.json + vlash.json, possibly under "
                "pretrained_model/ or checkpoints/last/pretrained_model/) nor a LeRobot "
                "pretrained dir (config.json)"
            )
        raw = read_config(p)
    elif p.is_absolute() or path.startswith((".", "~")) or path.count("/") > 1:
        raise FileNotFoundError(f"--policy.path {path} does not exist")
    else:  # a hub id (owner/name): LeRobot downloads the config
        from lerobot.configs.policies import PreTrainedConfig

        cfg = PreTrainedConfig.from_pretrained(path)
        raw = {
            "type": cfg.type,
            "input_features": {
                k: {"type": v.type.value, "shape": list(v.shape)}
                for k, v in (cfg.input_features or {}).items()
            },
            "output_features": {
                k: {"type": v.type.value, "shape": list(v.shape)}
                for k, v in (cfg.output_features or {}).items()
            },
            "action_feature_names": getattr(cfg, "action_feature_names", None),
        }
    ptype = str(raw.get("type", ""))
    if not ptype:
        raise ValueError(f"{path}: config.json has no policy 'type'")
    return PolicySource(str(path), ptype, policy_features(raw), None, None, False)


@dataclass(frozen=True)
class PolicyFactory:
    """Picklable: builds the policy of `source` (once, where inference runs)."""

    source: PolicySource
    action_space: ActionSpace
    device: str = "cpu"
    num_steps: int | None = None
    seed: int | None = None
    num_threads: int | None = None

    def __call__(self) -> Any:
        src = self.source
        threads = self.num_threads
        if threads is None and self.device == "cpu":
            threads = max(1, (os.cpu_count() or 2) - 1)
        if threads is not None:
            import torch

            torch.set_num_threads(threads)
        if src.vlash_checkpoint:
            _, allowed = pretrained.REGISTRY.get(src.policy_type, (None, ()))
            wanted: dict[str, Any] = {
                "device": self.device,
                "num_steps": self.num_steps,
                "seed": self.seed,
            }
            overrides = {k: v for k, v in wanted.items() if k in allowed and v is not None}
            if "device" not in allowed and self.device != "cpu":
                log.warning(
                    "%s checkpoints load on the device of their own config (LeRobot's "
                    "from_pretrained); --policy.device=%s is not applied here",
                    src.policy_type,
                    self.device,
                )
            policy, _ = pretrained.load(src.path, **overrides)
            if policy.action_space != self.action_space:  # e.g. the robot's rate limit added
                from vlash.policies.respaced import WithActionSpace

                policy = WithActionSpace(policy, self.action_space)
            return policy
        from vlash.policies import lerobot_adapters as _la

        policy, pre, post = _la.load_policy(src.policy_type, src.path)
        return _la.LeRobotChunkPolicy(policy, pre, post, self.action_space)
