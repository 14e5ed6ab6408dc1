"""A from-scratch LeRobot SmolVLA for the manipulation suite, written as a LeRobot checkpoint
that `vlash train` fine-tunes (configs/train/smolvla_manip_{plain,offsets}.yaml).

The published SmolVLA (`lerobot/smolvla_base`, SmolVLM2-500M inside) cannot be downloaded
here, so this builds LeRobot's own `SmolVLAPolicy` and processors (`make_pre_post_processors`:
normalization from the demos' statistics, LeRobot's tokenizer step) around a small SmolVLM
written locally (`vlash.policies.local_smolvlm`, shape `MANIP_SMOLVLM`) with random weights,
every part trainable (`freeze_vision_encoder` and `train_expert_only` off: nothing in it is
pre-trained). With network access, `--policy.pretrained_path=lerobot/smolvla_base` in the
same configs fine-tunes the real one instead (its 512 px input resizes the 64 px camera).

The VLM directory's path is recorded in the checkpoint as given (SmolVLA and LeRobot's
tokenizer step load it by name), so a relative `--out` (the default, outputs/manip/...) ties
the checkpoints to the working directory they were written from: run from the repository
root, as every manipulation command does.

    python -m vlash.sim.manip.smolvla_base --dataset outputs/manip/dataset \
        --out outputs/manip/smolvla_base
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from vlash.policies.local_smolvlm import SmolVLMShape, write_smolvlm
from vlash.sim.manip.tasks import IMAGE_KEY, ManipConfig

MANIP_SMOLVLM = SmolVLMShape(
    hidden_size=128, intermediate_size=256, num_hidden_layers=4, num_attention_heads=4,
    num_key_value_heads=2, head_dim=32, vision_hidden_size=64, vision_intermediate_size=128,
    vision_layers=2, vision_heads=2, patch_size=8, image_size=ManipConfig().image_size,
    scale_factor=2,
)  # fmt: skip
"""4 text layers of width 128 (the action expert: 4 layers of width 96), a 2-layer vision
tower at the camera's 64 px: 16 image tokens. Sized to train on a CPU in tens of minutes."""
HORIZON = 16
"""Chunk length, the small VLA's (`vlash.bench.manipulation`)."""
TOKENS = 48
"""Tokenizer max length: the longest instruction is 41 characters (+ LeRobot's newline)."""
VLM_DIR = "vlm"


def write_base(
    out: str | Path,
    dataset_root: str | Path,
    *,
    repo_id: str = "vlash/manip_sim",
    shape: SmolVLMShape = MANIP_SMOLVLM,
    horizon: int = HORIZON,
    num_steps: int = 10,
    seed: int = 0,
) -> Path:
    """An untrained SmolVLA checkpoint in LeRobot's layout at `out` (config.json,
    model.safetensors, pre/post-processors) with its VLM directory at out/vlm. Features and
    normalization statistics are the dataset's (LeRobot's metadata)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from vlash.core import features as _features

    out = Path(out)
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    feats = dataset_to_policy_features(meta.features)
    needed = (_features.STATE, _features.ACTION, IMAGE_KEY)
    missing = [k for k in needed if k not in feats]
    if missing:
        raise ValueError(f"{dataset_root}: dataset lacks {missing} (has {sorted(feats)})")
    image = feats[IMAGE_KEY].shape
    if tuple(image[1:]) != (shape.image_size, shape.image_size):
        raise ValueError(
            f"camera {tuple(image)} does not match the VLM's {shape.image_size} px input"
        )
    vlm = write_smolvlm(out / VLM_DIR, shape)
    config = SmolVLAConfig(
        input_features={k: feats[k] for k in (_features.STATE, IMAGE_KEY)},
        output_features={_features.ACTION: feats[_features.ACTION]},
        chunk_size=horizon,
        n_action_steps=horizon,
        num_steps=num_steps,
        vlm_model_name=str(vlm),
        load_vlm_weights=False,
        num_vlm_layers=shape.num_hidden_layers,
        resize_imgs_with_padding=(shape.image_size, shape.image_size),
        tokenizer_max_length=TOKENS,
        freeze_vision_encoder=False,
        train_expert_only=False,
        device="cpu",
    )
    torch.manual_seed(seed)
    policy = SmolVLAPolicy(config)
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats)
    policy.save_pretrained(str(out))
    pre.save_pretrained(str(out))
    post.save_pretrained(str(out))
    return out


def parameter_count(policy: Any) -> int:
    return sum(p.numel() for p in policy.parameters())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vlash.sim.manip.smolvla_base", description=__doc__.split("\n")[0])  # fmt: skip
    p.add_argument("--dataset", type=Path, default=Path("outputs/manip/dataset"))
    p.add_argument("--out", type=Path, default=Path("outputs/manip/smolvla_base"))
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    write_base(a.out, a.dataset, seed=a.seed)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
