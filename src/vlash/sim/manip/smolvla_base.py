"""A from-scratch LeRobot SmolVLA for the manipulation suite, written as a LeRobot checkpoint
that `vlash train` fine-tunes (configs/train/smolvla_manip_{plain,offsets}.yaml).

The published SmolVLA (`lerobot/smolvla_base`, SmolVLM2-500M inside) cannot be downloaded
here, so this builds LeRobot's own `SmolVLAPolicy` and processors (`make_pre_post_processors`:
normalization from the demos' statistics, LeRobot's tokenizer step) around a small SmolVLM
written locally (`vlash.policies.local_smolvlm`, shape `MANIP_SMOLVLM`) with random weights,
every part trainable (`freeze_vision_encoder` and `train_expert_only` off).

The stand-in for the VLM's pre-training: `--vision_steps N` first trains the vision tower and
connector (the image tokens SmolVLA reads) to regress every cube's and pad's position from
the camera, on scripted-expert frames (`encoder_pretrain.fit_positions`, the small VLA's
recipe). From random weights, behaviour cloning on these demos does not learn to find the
cube: measured, a from-scratch SmolVLA after 3,000 steps predicted the demos' chunks with
0.088 rad error (0.105 with the images shuffled between samples, 0.137 holding the state)
and scored 0/32 on pick_place; pre-trained this way and fine-tuned 5,000 steps it still
scored 3/32 (docs/benchmarks/manipulation.md, docs/results/bench_manipulation_smolvla.json). The simulator's labels are used here only; the policy sees
the camera, the joint state and the instruction. With network access,
`--policy.pretrained_path=lerobot/smolvla_base` in the same configs is the intended route to
the real one (not run here: it cannot be downloaded, and its camera keys may need renaming).

The VLM directory's path is recorded in the checkpoint as given (SmolVLA and LeRobot's
tokenizer step load it by name), so a relative `--out` (the default, outputs/manip/...) ties
the checkpoints to the working directory they were written from: run from the repository
root, as every manipulation command does.

    python -m vlash.sim.manip.smolvla_base --dataset outputs/manip/dataset \
        --out outputs/manip/smolvla_base --vision_steps 1000
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vlash.cli_args import parse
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
    vision_frames: dict[str, tuple[Any, Any]] | None = None,
    vision_steps: int = 1000,
) -> tuple[Path, dict[str, float]]:
    """A SmolVLA checkpoint in LeRobot's layout at `out` (config.json, model.safetensors,
    pre/post-processors) with its VLM directory at out/vlm; features and normalization
    statistics are the dataset's (LeRobot's metadata). vision_frames (`collect_frames`:
    task -> images, object positions): pre-train the vision tower on them for
    `vision_steps` first. Returns (out, per task the held-out position rms error in metres;
    empty without pre-training)."""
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
    errors = (
        pretrain_vision(policy, vision_frames, vision_steps, seed=seed) if vision_frames else {}
    )
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats)
    policy.save_pretrained(str(out))
    pre.save_pretrained(str(out))
    post.save_pretrained(str(out))
    return out, errors


def pretrain_vision(
    policy: Any, frames: dict[str, tuple[Any, Any]], steps: int, seed: int = 0
) -> dict[str, float]:
    """Train SmolVLA's vision tower + connector in place on object positions from the image
    tokens it feeds the VLM (flattened, so the head sees where each token is), with the
    policy's own image scaling ([0, 1] -> [-1, 1], `SmolVLAPolicy.prepare_images`)."""
    from vlash.sim.manip.encoder_pretrain import fit_positions

    vlm = policy.model.vlm_with_expert
    parts = vlm.get_vlm_model()
    params = [*parts.vision_model.parameters(), *parts.connector.parameters()]
    size = policy.config.resize_imgs_with_padding[0]
    image = next(iter(frames.values()))[0]
    if tuple(image.shape[-2:]) != (size, size):
        raise ValueError(f"frames are {tuple(image.shape[-2:])} px, the policy reads {size} px")
    feature_dim = vlm.embed_image(image[:1] * 2.0 - 1.0).flatten(1).shape[1]
    was_training = policy.training
    policy.train()
    try:
        return fit_positions(
            lambda x: vlm.embed_image(x * 2.0 - 1.0).flatten(1), params, feature_dim, frames,
            steps, seed=seed,
        )  # fmt: skip
    finally:
        policy.train(was_training)


@dataclass(frozen=True)
class SmolvlaBaseConfig:
    """Write a from-scratch LeRobot SmolVLA for the manipulation suite (a LeRobot checkpoint)."""

    dataset: Path = Path("outputs/manip/dataset")  # the manipulation demos (normalization stats)
    out: Path = Path("outputs/manip/smolvla_base")  # the checkpoint directory to write
    seed: int = 0  # weights and rollout seed
    vision_steps: int = 1000  # vision pre-training steps on object positions (0: none)
    rollouts: int = 2  # expert rollouts per task, for frames
    envs: int = 32  # environments per rollout, for frames


def main(argv: list[str] | None = None) -> int:
    a = parse(SmolvlaBaseConfig, argv, prog="python -m vlash.sim.manip.smolvla_base")
    t0 = time.perf_counter()
    frames = None
    if a.vision_steps > 0:
        from vlash.sim.manip.encoder_pretrain import collect_frames

        frames = collect_frames(
            ("pick_place", "stack", "sort"), a.rollouts, a.envs, 3, MANIP_SMOLVLM.image_size, a.seed
        )
    _, errors = write_base(
        a.out, a.dataset, seed=a.seed, vision_frames=frames, vision_steps=a.vision_steps
    )
    rms = ", ".join(f"{k} {100 * v:.2f} cm" for k, v in errors.items())
    print(
        f"wrote {a.out} in {time.perf_counter() - t0:.0f} s"
        + (f"; held-out rms {rms}" if rms else "")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
