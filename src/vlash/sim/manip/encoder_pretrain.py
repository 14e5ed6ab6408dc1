"""Pre-training the small VLA's keypoint image encoder on simulator labels.

Behaviour cloning alone does not teach the keypoint encoder to find the cubes here: with a
few hundred demonstrations the policy reads where the arm is going from the arm itself (its
joint state, and the arm in the image) and ignores the cubes: measured on the shipped setup,
the chunk predicted at an episode's first frame, before the arm moves, has zero correlation
with where the expert goes (r = -0.1 .. 0.1 for x and y, 2,000-5,000 steps, with and without
state noise and DART-style demos), so the arm never reaches the cube. The same encoder
learns to locate the cubes within 300 steps when it is asked to directly.

So before fine-tuning, the image stem and the spatial-softmax keypoints are trained to
regress every object's position (the x, y of each cube and pad, `ManipTask.world_state`)
from the front-camera image, on frames of scripted-expert rollouts of every task (the arm
in all its poses, cubes carried), one linear head per task. The simulator's labels are used
at training time only: the deployed policy sees the camera, the joint state and the
instruction, nothing else. Fine-tuning then starts from these weights
(`PolicyConfig.init_encoder`) and keeps training them.

    python -m vlash.sim.manip.encoder_pretrain --out outputs/manip/encoder.safetensors
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from vlash.cli_args import parse
from vlash.core.images import to_float_images
from vlash.policies.small_vla import ENCODER_PREFIXES, SmallVLA, SmallVLAConfig


def _object_xy(task) -> np.ndarray:
    """[B, 2 * (cubes + pads)] every cube's and pad's x, y (the labels)."""
    cubes = task.cube_poses()[:, :, :2].reshape(task.num_envs, -1)
    return np.hstack([cubes, task.pad_xy.reshape(task.num_envs, -1)])


def collect_frames(
    tasks: tuple[str, ...], rollouts: int, envs: int, every: int, image_size: int, seed: int
) -> dict[str, tuple[Tensor, Tensor]]:
    """task -> (images [N, 3, S, S] in [0, 1], object x, y [N, D]) from expert rollouts."""
    from vlash.sim.manip.expert import ManipExpert
    from vlash.sim.manip.tasks import IMAGE_KEY, make_manip_task

    out = {}
    for k, name in enumerate(tasks):
        task = make_manip_task(name, envs, seed=seed)
        expert = ManipExpert(task, seed=seed + 7 * k)
        images, labels = [], []
        try:
            for r in range(rollouts):
                task.reset(seed + 100 * k + r)
                expert.reset()
                tick = 0
                while not task.done().all():
                    if tick % every == 0:
                        obs = task.get_observation()
                        live = ~task.done()
                        images.append(to_float_images(obs[IMAGE_KEY][live], image_size))
                        labels.append(torch.as_tensor(_object_xy(task)[live], dtype=torch.float32))
                    task.send_action(expert.act())
                    tick += 1
        finally:
            task.close()
        out[name] = (torch.cat(images), torch.cat(labels))
    return out


def fit_positions(
    encode: Callable[[Tensor], Tensor],
    params: list[nn.Parameter],
    feature_dim: int,
    frames: dict[str, tuple[Tensor, Tensor]],
    steps: int = 2000,
    batch_size: int = 64,
    lr: float = 1e-3,
    seed: int = 0,
) -> dict[str, float]:
    """Train `params` (an image encoder: images [N, 3, S, S] in [0, 1] -> `encode` ->
    features [N, feature_dim]) with one linear head per task to regress the standardized
    object positions, a tenth of each task's frames held out. Returns per task the held-out
    rms error in metres."""
    heads = nn.ModuleDict(
        {name: nn.Linear(feature_dim, y.shape[1]) for name, (_, y) in frames.items()}
    )
    opt = torch.optim.AdamW([*params, *heads.parameters()], lr=lr)
    gen = torch.Generator().manual_seed(seed)
    split, stats = {}, {}
    for name, (x, y) in frames.items():
        perm = torch.randperm(len(x), generator=gen)
        cut = max(1, len(x) // 10)
        split[name] = (perm[cut:], perm[:cut])
        stats[name] = (y.mean(0), y.std(0).clamp_min(1e-3))
    names = list(frames)
    for step in range(steps):
        name = names[step % len(names)]
        x, y = frames[name]
        train_idx = split[name][0]
        idx = train_idx[torch.randint(len(train_idx), (batch_size,), generator=gen)]
        mean, std = stats[name]
        loss = ((heads[name](encode(x[idx])) - (y[idx] - mean) / std) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    errors = {}
    with torch.no_grad():
        for name, (x, y) in frames.items():
            held = split[name][1]
            mean, std = stats[name]
            pred = heads[name](encode(x[held])) * std + mean
            errors[name] = float(((pred - y[held]) ** 2).mean().sqrt())
    return errors


def pretrain(
    config: SmallVLAConfig,
    frames: dict[str, tuple[Tensor, Tensor]],
    steps: int = 2000,
    batch_size: int = 64,
    lr: float = 1e-3,
    seed: int = 0,
) -> tuple[dict[str, Tensor], dict[str, float]]:
    """Train a fresh SmallVLA's stem + keypoints (one linear head per task over the
    flattened keypoints) on standardized object positions. Returns (the encoder's state
    dict, per task the final held-out rms error in metres)."""
    if config.encoder != "keypoints":
        raise ValueError(f"pre-training needs encoder='keypoints', got {config.encoder!r}")
    torch.manual_seed(seed)
    model = SmallVLA(config)
    assert model.keypoints is not None

    def encode(images: Tensor) -> Tensor:
        return model.keypoints(model.stem(images * 2.0 - 1.0)).flatten(1)  # type: ignore[misc]

    params = [p for n, p in model.named_parameters() if n.startswith(ENCODER_PREFIXES)]
    errors = fit_positions(
        encode, params, 2 * config.keypoints, frames, steps, batch_size, lr, seed
    )
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return {k: v for k, v in state.items() if k.startswith(ENCODER_PREFIXES)}, errors


@dataclass(frozen=True)
class EncoderPretrainConfig:
    """Pre-train the small VLA's keypoint image encoder on simulator labels."""

    out: Path  # safetensors file to write (required)
    tasks: str = "pick_place,stack,sort"  # the tasks whose frames it trains on, comma-separated
    rollouts: int = 2  # expert rollouts per task
    envs: int = 32  # environments per rollout
    every: int = 3  # keep every n-th tick
    steps: int = 2000  # training steps
    image_size: int = 48  # the camera's side, in pixels
    keypoints: int = 16  # spatial-softmax keypoints
    seed: int = 0  # rollout and training seed


def main(argv: list[str] | None = None) -> int:
    a = parse(EncoderPretrainConfig, argv, prog="python -m vlash.sim.manip.encoder_pretrain")
    from safetensors.torch import save_file

    t0 = time.perf_counter()
    frames = collect_frames(
        tuple(a.tasks.split(",")), a.rollouts, a.envs, a.every, a.image_size, a.seed
    )
    config = SmallVLAConfig(
        image_size=a.image_size, encoder="keypoints", keypoints=a.keypoints, state_dim=6,
        action_dim=6,
    )  # fmt: skip
    weights, errors = pretrain(config, frames, steps=a.steps, seed=a.seed)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    save_file(weights, str(a.out))
    n = sum(len(x) for x, _ in frames.values())
    print(
        f"encoder: {n} frames, {a.steps} steps, {time.perf_counter() - t0:.0f} s; held-out rms "
        + ", ".join(f"{k} {100 * v:.2f} cm" for k, v in errors.items())
        + f" -> {a.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
