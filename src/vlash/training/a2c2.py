"""Train A2C2's correction head (`vlash.policies.a2c2`) on a frozen base policy.

    vlash train a2c2 --base_path=outputs/.../goalie-delta-plain --mode=naive --max_delay=4
    vlash train a2c2 configs/train/a2c2_flow_mixer.yaml --base_path=...

As in the paper, offline on the base policy's own demonstrations under simulated delay: for
an anchor frame c of a demo and a delay d ~ U{0..max_delay}, the base policy plans a chunk
from the observation at c, conditioned as the deployment `mode` conditions it (naive /
rtc_train: the state at c; vlash / vlash_rtc_train: the state rolled forward over the d
actions that run during inference, by the action space's rules; rtc_train modes also get
those d actions as their clean prefix). Each chunk index i the mode executes lands at demo
tick t (RTC timing: t = c + i for i >= d; vlash: t = c + d + i); the head sees the newest
observation at t, the chunk, its planning observation and i, and learns the residual
a_t - chunk[i] (MSE, normalized by the residuals' std). The base policy never trains.

The demos are the base checkpoint's (its `vlash.sim` task regenerated with the same
settings and seed), or a LeRobot dataset (`dataset_repo_id` / `dataset_root`).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, get_args

import numpy as np
import torch

from vlash.core import features as _features
from vlash.core.rollforward import rollforward
from vlash.policies import a2c2 as _a2c2

A2C2Mode = Literal["naive", "vlash", "rtc_train", "vlash_rtc_train"]
A2C2_MODES: tuple[A2C2Mode, ...] = get_args(A2C2Mode)


@dataclass(frozen=True)
class A2C2TrainConfig:
    base_path: str = ""
    """The frozen base checkpoint (a `vlash.policies.pretrained` directory)."""
    mode: A2C2Mode = "naive"
    """The engine mode the corrector will run under (fixes how base chunks are aligned)."""
    max_delay: int = 4
    """Delays d ~ U{0..max_delay} simulated in training."""
    output_dir: str = "outputs/a2c2"
    """The head (a2c2.safetensors + a2c2.json) goes here."""
    episodes: int = 1024
    """Demos regenerated from the base's sim task (ignored with dataset_repo_id)."""
    demo_seed: int | None = None
    """Seed of the regenerated demos; None: the base checkpoint's training seed (its demos)."""
    dataset_repo_id: str | None = None
    """Train on this LeRobot dataset's demos instead of regenerating the sim task's."""
    dataset_root: str | None = None
    """A local root of that dataset."""
    anchors: int = 16384
    """Chunk start frames sampled (each gives one sample per executed index)."""
    steps: int = 3000
    """Optimizer steps of the head (the base stays frozen)."""
    batch_size: int = 512
    """Samples per step."""
    lr: float = 1e-3
    """AdamW learning rate."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    hidden: int = 256
    """Width of the head's MLP."""
    layers: int = 3
    """Depth of the head's MLP."""
    seed: int = 0
    """Training seed of the head."""
    val_fraction: float = 0.05
    """Share of the samples held out for the validation loss."""
    num_threads: int = 1
    """Torch threads."""
    progress: bool = True
    """A progress bar."""

    def __post_init__(self) -> None:
        if self.mode not in A2C2_MODES:
            raise ValueError(f"unknown mode {self.mode!r}; valid: {list(A2C2_MODES)}")
        if self.max_delay < 0:
            raise ValueError(f"max_delay must be >= 0, got {self.max_delay}")
        if self.steps < 1 or self.batch_size < 1 or self.anchors < 16:
            raise ValueError("steps and batch_size must be >= 1 and anchors >= 16")
        if not 0.0 < self.val_fraction < 0.5:
            raise ValueError(f"val_fraction must be in (0, 0.5), got {self.val_fraction}")


@dataclass
class Samples:
    obs: np.ndarray
    """[N, O] the newest observation at the executed tick."""
    chunk_obs: np.ndarray
    """[N, O] the observation the chunk was planned from (as conditioned)."""
    chunk: np.ndarray
    """[N, H, A]"""
    index: np.ndarray
    """[N] int"""
    target: np.ndarray
    """[N, A] the demo's action at the executed tick."""
    anchor: np.ndarray
    """[N] which anchor the sample came from (the validation split is by anchor)."""

    def take(self, rows: np.ndarray) -> Samples:
        return Samples(*(getattr(self, f)[rows] for f in self.__dataclass_fields__))


def _source(cfg: A2C2TrainConfig, meta):
    from vlash.data import offsets as _offsets

    if cfg.dataset_repo_id:
        return _offsets.LeRobotSource.from_repo(cfg.dataset_repo_id, root=cfg.dataset_root)
    if meta.sim_task is None:
        raise ValueError(
            f"{cfg.base_path} was not trained on a vlash.sim task: give its demonstrations "
            "with --dataset_repo_id (and --dataset_root)"
        )
    from vlash.sim import demos as _demos

    t = meta.sim_task
    if t.observation != "symbolic":
        raise ValueError(
            "the A2C2 head reads observation vectors: image checkpoints are not supported"
        )
    seed = (
        cfg.demo_seed if cfg.demo_seed is not None else (meta.training.seed if meta.training else 0)
    )
    return _offsets.TrajectorySource(
        _demos.expert_trajectories(
            t.task,
            cfg.episodes,
            t.action_kind,
            seed,
            t.disturbance,
            suite=t.suite,
            action_noise=t.action_noise,
            experts=t.experts,
        )
    )


def build_samples(cfg: A2C2TrainConfig, policy, source, rng: np.random.Generator) -> Samples:
    """The offline samples (module docstring): base chunks computed once per anchor."""
    from vlash.runtime.interfaces import RTCGuidance

    state = source.state.numpy().astype(np.float64)
    action = source.action.numpy().astype(np.float64)
    env_keys = [k for k in (_features.ENV_STATE,) if k in source.low_dim]
    env = {k: source.low_dim[k].numpy().astype(np.float64) for k in env_keys}
    starts, ends = source.episode_bounds
    ep_of = np.repeat(np.arange(len(starts)), ends - starts)
    space, h = policy.action_space, int(policy.horizon)
    rolls = cfg.mode in ("vlash", "vlash_rtc_train")
    prefixed = cfg.mode in ("rtc_train", "vlash_rtc_train")
    if prefixed and not getattr(policy, "supports_prefix", False):
        raise ValueError(
            f"mode {cfg.mode} hands the base the pending actions as a prefix: {cfg.base_path} "
            "was not trained with training-time RTC"
        )
    rows = rng.integers(0, len(state), size=cfg.anchors)
    delays = rng.integers(0, cfg.max_delay + 1, size=cfg.anchors)
    parts: list[Samples] = []
    for d in np.unique(delays):
        sel = np.flatnonzero(delays == d)
        c = rows[sel]
        end = ends[ep_of[c]]
        # the d demo actions that run during inference (an episode's end repeats its last)
        pend_rows = np.minimum(c[:, None] + np.arange(d), end[:, None] - 1)
        pending = action[pend_rows]  # [n, d, A]
        cond_state = rollforward(state[c], pending, space) if (rolls and d) else state[c]
        obs = {_features.STATE: cond_state.astype(np.float32)}
        obs.update({k: v[c].astype(np.float32) for k, v in env.items()})
        rtc = None
        if prefixed:
            prev = np.zeros((len(c), h, action.shape[1]))
            prev[:, :d] = pending
            rtc = RTCGuidance(prev, int(d), int(d), max(int(d), 1), use="prefix")
        chunks = np.concatenate(
            [
                policy.infer(
                    {k: v[i : i + 4096] for k, v in obs.items()},
                    None
                    if rtc is None
                    else replace(rtc, prev_actions=rtc.prev_actions[i : i + 4096]),
                )
                for i in range(0, len(c), 4096)
            ]
        )
        chunk_obs = np.concatenate([obs[_features.STATE], *(obs[k] for k in env_keys)], axis=-1)
        shift = int(d) if cfg.mode == "vlash" else 0
        first = 0 if cfg.mode == "vlash" else int(d)
        for i in range(first, h):
            t = c + shift + i
            ok = t < end
            tt = t[ok]
            latest = np.concatenate([state[tt], *(env[k][tt] for k in env_keys)], axis=-1)
            parts.append(
                Samples(
                    latest,
                    chunk_obs[ok].astype(np.float64),
                    chunks[ok],
                    np.full(int(ok.sum()), i),
                    action[tt],
                    sel[ok],
                )
            )
    return Samples(
        *(np.concatenate([getattr(p, f) for p in parts]) for f in Samples.__dataclass_fields__)
    )


def train(cfg: A2C2TrainConfig) -> Path:
    """Train and save the head to `cfg.output_dir`; returns it."""
    from tqdm import tqdm

    from vlash.policies import pretrained

    if not cfg.base_path:
        raise ValueError("base_path is required: the base checkpoint the head corrects")
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    policy, meta = pretrained.load(cfg.base_path)
    if hasattr(policy, "generator"):
        policy.generator.manual_seed(cfg.seed)
    start = time.perf_counter()
    source = _source(cfg, meta)
    data = build_samples(cfg, policy, source, rng)
    keys = (_features.STATE, *(k for k in (_features.ENV_STATE,) if k in source.low_dim))
    head_cfg = _a2c2.A2C2Config(
        obs_keys=keys,
        obs_dim=data.obs.shape[1],
        action_dim=data.target.shape[1],
        horizon=int(policy.horizon),
        hidden=cfg.hidden,
        layers=cfg.layers,
    )
    head = _a2c2.A2C2Head(head_cfg)
    base = data.chunk[np.arange(len(data.index)), data.index]
    residual = data.target - base
    frames = np.concatenate(
        [source.state.numpy(), *(source.low_dim[k].numpy() for k in keys[1:])], axis=-1
    )
    act = source.action.numpy()
    head.set_stats(
        obs=(frames.mean(0), frames.std(0)),
        action=(act.mean(0), act.std(0)),
        residual=(residual.mean(0), residual.std(0)),
    )
    n_anchor = cfg.anchors
    val_anchor = rng.random(n_anchor) < cfg.val_fraction
    val = val_anchor[data.anchor]
    tr, va = data.take(np.flatnonzero(~val)), data.take(np.flatnonzero(val))

    def tensors(s: Samples):
        return (
            torch.as_tensor(s.obs, dtype=torch.float32),
            torch.as_tensor(s.chunk_obs, dtype=torch.float32),
            torch.as_tensor(s.chunk, dtype=torch.float32),
            torch.as_tensor(s.index, dtype=torch.int64),
            torch.as_tensor(s.target, dtype=torch.float32),
        )

    t_tr, t_va = tensors(tr), tensors(va)
    rm, rs = head.residual_mean, head.residual_std

    def loss_of(batch) -> torch.Tensor:
        o, co, ch, ix, tgt = batch
        base_a = ch[torch.arange(len(ix)), ix]
        want = (tgt - base_a - rm) / rs
        return ((head(o, co, ch, ix) - want) ** 2).mean()

    def mse_actions(batch, zero: bool = False) -> float:
        """Mean squared action error (action units) of the corrected (or the base) action."""
        o, co, ch, ix, tgt = batch
        base_a = ch[torch.arange(len(ix)), ix]
        with torch.no_grad():
            pred = base_a if zero else base_a + head.residual(o, co, ch, ix)
        return float(((pred - tgt) ** 2).mean())

    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    warm = max(1, cfg.steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda s: (
            min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(1.0, s / cfg.steps)))
        ),
    )
    gen = torch.Generator().manual_seed(cfg.seed)
    n = len(t_tr[0])
    losses: list[float] = []
    head.train()
    for _ in tqdm(range(cfg.steps), desc="train a2c2", disable=not cfg.progress, file=sys.stderr):
        idx = torch.randint(0, n, (min(cfg.batch_size, n),), generator=gen)
        loss = loss_of(tuple(x[idx] for x in t_tr))
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(head.parameters(), 1.0)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
    head.eval()
    wall = time.perf_counter() - start
    training = {
        "steps": cfg.steps,
        "batch_size": cfg.batch_size,
        "lr": cfg.lr,
        "seed": cfg.seed,
        "samples": int(n),
        "val_samples": int(len(t_va[0])),
        "final_loss": float(np.mean(losses[-100:])),
        "val_action_mse_base": mse_actions(t_va, zero=True),
        "val_action_mse_corrected": mse_actions(t_va),
        "wall_s": round(wall, 1),
        "base_training": None if meta.training is None else vars(meta.training),
    }
    out = _a2c2.save(
        head,
        _a2c2.A2C2Meta(head_cfg, str(cfg.base_path), cfg.mode, cfg.max_delay, training),
        cfg.output_dir,
    )
    print(
        f"{out}: A2C2 head for {cfg.mode} trained in {wall:.1f} s on {n} samples; validation "
        f"action MSE {training['val_action_mse_base']:.4g} (base) -> "
        f"{training['val_action_mse_corrected']:.4g} (corrected)",
        flush=True,
    )
    return out


def main(argv: list[str] | None = None) -> int:
    from vlash.cli_args import parse

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("--"):  # vlash train a2c2 CONFIG.yaml [--a.b=c ...]
        argv[0] = f"--config_path={argv[0]}"
    cfg = parse(A2C2TrainConfig, argv, prog="vlash train a2c2")
    train(cfg)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
