"""Typed training configuration, read from YAML with `--a.b=c` overrides (draccus).

Defaults are the paper's appendix: AdamW lr 5e-5, betas (0.9, 0.95), weight decay 1e-10,
cosine decay with 1,000 warmup steps down to 2.5e-6 over 30,000 steps. The flow mixer's
configs (`vlash.bench.delays_train`, configs/train/flow_mixer_*.yaml) set their own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class SimExpertConfig:
    """Rollouts of a `vlash.sim.tasks` scripted expert (zero delay, re-planning every tick;
    successful episodes only), generated in memory (`vlash.sim.demos.expert_trajectories`)."""

    task: str = "goalie"
    episodes: int = 1024
    disturbance: float = 1.0
    seed: int = 0
    suite: Literal["kinematic", "dynamics"] = "kinematic"
    """The arm model (`vlash.sim.arm`): speed-limited position steps (kinematic) or a PD
    servo with inertia and an acceleration limit, state [q, qdot] (dynamics)."""
    action_noise: float = 0.0
    """Std of the Gaussian noise the env adds to every joint command, in units of the
    joint's full-speed step per tick (0.1 = PI's Kinetix protocol)."""
    experts: int = 1
    """How many scripted-expert variants (gains, timings) the demos mix, one per env."""
    observation: Literal["symbolic", "image"] = "symbolic"
    """image: the demos also carry the rendered `observation.images.top` frames."""


@dataclass(frozen=True)
class DatasetConfig:
    """kind: "lerobot" (a LeRobotDataset v3.0: repo_id, optional local root), "synthetic"
    (the in-memory reaching task of `vlash.data.synthetic`) or "sim_expert" (`sim`).
    action_kind: how the recorded actions drive the state (saved in the checkpoint's action
    space; for sim_expert it also selects the task's action kind)."""

    kind: Literal["lerobot", "synthetic", "sim_expert"] = "synthetic"
    repo_id: str | None = None
    root: str | None = None
    max_offset: int = 3
    shared_observation: bool = True
    state_from: Literal["state", "action"] = "state"
    action_kind: Literal["delta", "absolute"] = "absolute"
    action_kinds: tuple[str, ...] = ()
    """Per action dim (delta | absolute | discrete | effort), overriding action_kind; the
    checkpoint's ActionSpace. Empty: action_kind on every dim."""
    state_source: tuple[int, ...] = ()
    """Per state dim: the action dim that drives it, -1 for none. Empty: state i <- action i
    (none for an effort dim)."""
    action_scale: tuple[float, ...] = ()
    """Per action dim: state units per action unit (ActionSpace.scale). Empty: 1."""
    action_low: tuple[float, ...] = ()
    """Per action dim: the env's clip bounds (ActionSpace.low / high). Empty: unbounded."""
    action_high: tuple[float, ...] = ()
    action_gain: tuple[float, ...] = ()
    """Per action dim: an absolute dim's lag per step (ActionSpace.gain, from
    vlash.core.calibrate). Empty: 1 (targets reached in one step)."""
    action_hold: tuple[float, ...] = ()
    """Per action dim: the hold value before any command (nan: the default). Empty: defaults."""
    synthetic_episodes: int = 16
    synthetic_length: int = 24
    sim: SimExpertConfig = field(default_factory=SimExpertConfig)


@dataclass(frozen=True)
class PolicyConfig:
    """type: small_vla | flow_mixer | a LeRobot type (pi0, pi05, smolvla: packed shared-observation
    training; act, diffusion, groot, pi0_fast, xvla: one offset per sample through the
    policy's own loss). pretrained_path: a checkpoint directory or a hub repo id (LeRobot
    policies load it with LeRobot's own `from_pretrained`).
    width / num_steps: None = the policy's own default (small_vla 64 / 10, flow_mixer 128 / 5)."""

    type: Literal[
        "small_vla", "flow_mixer", "pi0", "pi05", "smolvla", "act", "diffusion", "groot",
        "pi0_fast", "xvla",
    ] = "small_vla"  # fmt: skip
    pretrained_path: str | None = None
    horizon: int = 8
    width: int | None = None
    num_steps: int | None = None
    # small_vla sizes
    image_size: int = 32
    patch_size: int = 8
    max_text_len: int = 24
    depth: int = 2
    heads: int = 4
    image_encoder: Literal["patch", "conv", "keypoints"] = "patch"
    """SmallVLAConfig.encoder: linear patches, a 3x3 conv stem before them, or a two-layer
    conv stem with spatial-softmax keypoint tokens beside the patches."""
    keypoints: int = 16
    """SmallVLAConfig.keypoints: spatial-softmax tokens per camera (image_encoder=keypoints)."""
    state_noise: float = 0.0
    """small_vla training only: std of Gaussian noise on the normalized state input. With
    joint positions as state and few demos, a policy can predict most of a chunk from where
    the arm already is and never learn to read the camera (the copycat problem of behaviour
    cloning); noise on the state makes the image the reliable cue."""
    init_encoder: str | None = None
    """small_vla only: a safetensors file of pre-trained image-encoder weights (stem +
    keypoints) loaded before training, e.g. `python -m vlash.sim.manip.encoder_pretrain`."""
    image_shift: int = 0
    """small_vla training only: random shift of each image by up to this many pixels
    (replicate padding, then a random crop back to size; DrQ's / Diffusion Policy's crop
    augmentation) so few demonstrations still teach positions, not pixels."""
    # flow_mixer sizes (the RTC paper's MLP-Mixer)
    num_blocks: int = 4
    token_hidden: int = 32
    channel_hidden: int = 256
    # pi0.5 only: the authors' optional zero-initialized state projection
    pi05_state_projection: bool = False


@dataclass(frozen=True)
class OptimizerConfig:
    lr: float = 5e-5
    betas: tuple[float, float] = (0.9, 0.95)
    weight_decay: float = 1e-10
    eps: float = 1e-8
    grad_clip_norm: float = 10.0
    warmup_steps: int = 1000
    decay_steps: int = 30000
    decay_lr: float = 2.5e-6
    scale_to_steps: bool = True
    """A run shorter than `decay_steps` (``--steps=2000``) gets the schedule compressed to
    it, warm-up in proportion, as LeRobot's trainer does; False: exactly as configured."""


@dataclass(frozen=True)
class LoRAConfig:
    enabled: bool = False
    r: int = 16
    alpha: int = 32
    dropout: float = 0.0
    target_modules: tuple[str, ...] = ("qkv", "proj")
    modules_to_save: tuple[str, ...] = ("state_in", "action_in", "action_time", "action_out")


@dataclass(frozen=True)
class RTCTrainConfig:
    """Training-time RTC (Black et al. 2025, `vlash.core.rtc_train`): per sample a delay d
    over {0..max_delay} (0 = off) is drawn from `distribution` ("uniform", or "exponential"
    with p(d) ~ exp(-decay d)); the first d actions of the chunk are given clean (flow time 1)
    and carry no loss. state_offset_from_prefix: the state is the one after those d actions
    (s_t+d, chunk a_t : t+H): the sample of engine mode vlash_rtc_train; needs
    dataset.max_offset == max_delay. Otherwise d is independent of VLASH's offsets (plain
    rtc_train: dataset.max_offset = 0, state s_t)."""

    max_delay: int = 0
    distribution: Literal["uniform", "exponential"] = "uniform"
    decay: float = 1.0
    state_offset_from_prefix: bool = False


@dataclass(frozen=True)
class TrainConfig:
    """batch_size is per process and per micro-step; the effective batch is
    batch_size * grad_accum * processes (* Delta_max + 1 branches in shared mode).
    keep_last_n: step checkpoints kept after each save (0 = all). num_threads: torch
    intra-op threads for the run (None = torch's default; the flow mixer wants 1)."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    """The LeRobot dataset, its offsets (Δmax, shared observation) and action space."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """The policy to fine-tune (--policy.type) and where its weights start."""
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    """AdamW and the warm-up / cosine schedule (scaled to --steps unless decay_steps is set)."""
    lora: LoRAConfig = field(default_factory=LoRAConfig)
    """PEFT LoRA adapters instead of full fine-tuning (--lora.enabled=true)."""
    rtc_train: RTCTrainConfig = field(default_factory=RTCTrainConfig)
    """Training-time RTC: a random prefix of the chunk given as ground truth."""
    output_dir: str = "outputs/train"
    """Checkpoints (step dirs, pretrained_model) and the run's config go here."""
    steps: int = 30000
    """Optimizer steps in all."""
    batch_size: int = 32
    """Samples per process and micro-step."""
    grad_accum: int = 1
    """Micro-steps per optimizer step."""
    num_workers: int = 0
    """DataLoader worker processes."""
    seed: int = 0
    """Training seed (weights start, offsets, shuffling)."""
    save_every: int = 1000
    """Steps between checkpoints (and one at the end)."""
    keep_last_n: int = 3
    """Step checkpoints kept after each save (0 = all)."""
    log_every: int = 10
    """Steps between loss lines."""
    resume: bool = True
    """Continue from the newest checkpoint in output_dir when there is one."""
    cpu: bool = False
    """Train on the CPU (gloo between processes). A machine without CUDA needs no flag: the
    trainer picks the CPU itself (`vlash.training.trainer.make_accelerator`)."""
    num_threads: int | None = None
    """Torch intra-op threads for the run (None = torch's default; the flow mixer wants 1)."""
    progress: bool = True
    """A progress bar on the main process."""
