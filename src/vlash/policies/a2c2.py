"""A2C2's correction head (Sendai et al. 2025, "Leave No Observation Behind", arXiv 2509.23224).

A small MLP that runs on the control thread at every tick and adds a residual to the base
chunk's action, so the action executed reacts to the newest observation even while the
chunk was planned from an old one (asynchronous inference's delay, and the open-loop drift
inside a chunk). The base policy is frozen; the head is trained by `vlash.training.a2c2`.

    inputs   newest observation vector (state + environment state), the observation vector
             the chunk was planned from (the base policy's conditioning: its features), the
             base action for this tick, the whole base chunk, the index's one-hot
    output   residual r [A] (normalized by the residuals' std); action = base + r * std

The last layer starts at zero: an untrained head returns the base action exactly. The
per-tick forward runs in numpy for a small batch (a robot: torch's per-op overhead would be
most of the cost) and in torch on one intra-op thread for a simulator's large batch (on a
busy CPU a multi-threaded BLAS spends 10-30x the math on synchronization) (`vlash bench delays` reports
the head's p50/p99 per tick).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from vlash.core import features as _features
from vlash.policies.flow_mixer import NUMPY_MAX_BATCH, torch_threads
from vlash.policies.flow_mixer import _fast_erf as erf
from vlash.runtime.interfaces import CorrectionInput, Observation

WEIGHTS = "a2c2.safetensors"
META = "a2c2.json"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class A2C2Config:
    obs_keys: tuple[str, ...] = (_features.STATE, _features.ENV_STATE)
    """Observation vectors the head reads (concatenated in this order)."""
    obs_dim: int = 8
    action_dim: int = 2
    horizon: int = 8
    hidden: int = 256
    layers: int = 3


@dataclass(frozen=True)
class A2C2Meta:
    """What a saved head is: written as a2c2.json beside its weights."""

    config: A2C2Config
    base: str
    """The base checkpoint it corrects (its path as given to the trainer)."""
    mode: str
    """The engine mode whose chunk alignment it was trained for (naive, vlash, rtc_train...)."""
    max_delay: int
    training: dict[str, Any] = field(default_factory=dict)
    """steps, batch_size, lr, seed, samples, final_loss, wall_s."""
    format_version: int = FORMAT_VERSION


class A2C2Head(nn.Module):
    """The MLP plus the statistics it normalizes with (buffers: they travel in the weights)."""

    obs_mean: Tensor
    obs_std: Tensor
    action_mean: Tensor
    action_std: Tensor
    residual_mean: Tensor
    residual_std: Tensor

    def __init__(self, cfg: A2C2Config):
        super().__init__()
        self.cfg = cfg
        a, h = cfg.action_dim, cfg.horizon
        in_dim = 2 * cfg.obs_dim + a + h * a + h
        dims = [in_dim] + [cfg.hidden] * cfg.layers
        self.body = nn.ModuleList(nn.Linear(i, o) for i, o in zip(dims[:-1], dims[1:], strict=True))
        self.out = nn.Linear(cfg.hidden, a)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        for name, dim in (("obs", cfg.obs_dim), ("action", a), ("residual", a)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))
        self._params: tuple[list[tuple[np.ndarray, np.ndarray]], dict[str, np.ndarray]] | None = (
            None
        )

    def set_stats(self, **stats: tuple[np.ndarray, np.ndarray]) -> None:
        """stats: name (obs, action, residual) -> (mean, std); a std below 1e-6 reads 1e-6."""
        for name, (mean, std) in stats.items():
            getattr(self, f"{name}_mean").copy_(torch.as_tensor(mean, dtype=torch.float32))
            std_t = torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-6)
            getattr(self, f"{name}_std").copy_(std_t)

    def features(self, obs: Tensor, chunk_obs: Tensor, chunk: Tensor, index: Tensor) -> Tensor:
        """[B, in_dim] from raw obs [B, O], chunk_obs [B, O], chunk [B, H, A], index [B]."""
        om, osd = self.obs_mean, self.obs_std
        am, asd = self.action_mean, self.action_std
        c = (chunk - am) / asd
        base = c[torch.arange(c.shape[0]), index]
        onehot = nn.functional.one_hot(index, self.cfg.horizon).to(c.dtype)
        return torch.cat(
            [(obs - om) / osd, (chunk_obs - om) / osd, base, c.flatten(1), onehot], dim=-1
        )

    def forward(self, obs: Tensor, chunk_obs: Tensor, chunk: Tensor, index: Tensor) -> Tensor:
        """Normalized residual [B, A]."""
        x = self.features(obs, chunk_obs, chunk, index)
        for layer in self.body:
            x = nn.functional.gelu(layer(x))
        return self.out(x)

    def residual(self, obs: Tensor, chunk_obs: Tensor, chunk: Tensor, index: Tensor) -> Tensor:
        """Residual in action units [B, A]."""
        return self(obs, chunk_obs, chunk, index) * self.residual_std + self.residual_mean

    def numpy_residual(
        self, obs: np.ndarray, chunk_obs: np.ndarray, chunk: np.ndarray, index: int
    ) -> np.ndarray:
        """`residual` in numpy for small batches (a robot's batch of one): torch's per-op
        overhead is most of the cost there. The parameters are converted once (`_params`;
        an eval-mode head is not trained further)."""
        if self._params is None:
            layers = [
                (m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy())
                for m in [*self.body, self.out]
            ]
            stats = {k: v.detach().double().numpy() for k, v in self.named_buffers()}
            self._params = (layers, stats)
        layers, st = self._params
        c = (chunk - st["action_mean"]) / st["action_std"]
        onehot = np.zeros((chunk.shape[0], self.cfg.horizon))
        onehot[:, index] = 1.0
        om, osd = st["obs_mean"], st["obs_std"]
        x = np.concatenate(
            [(obs - om) / osd, (chunk_obs - om) / osd, c[:, index], c.reshape(len(c), -1), onehot],
            axis=-1,
        )
        for w, b in layers[:-1]:
            x = x @ w + b
            x = 0.5 * x * (1.0 + erf(x / np.sqrt(2.0)))  # exact GELU, as nn.GELU()
        w, b = layers[-1]
        return (x @ w + b) * st["residual_std"] + st["residual_mean"]

    def train(self, mode: bool = True) -> A2C2Head:
        self._params = None  # parameters may change: convert again when next needed
        return super().train(mode)


def obs_vector(observation: Observation, keys: tuple[str, ...]) -> np.ndarray:
    """[B, O]: the named observation vectors concatenated (float64); KeyError names the keys."""
    missing = [k for k in keys if k not in observation]
    if missing:
        raise KeyError(
            f"the A2C2 head reads {list(keys)}; the observation has no {missing} "
            f"(keys: {sorted(observation)})"
        )
    parts = [np.asarray(observation[k], dtype=np.float64) for k in keys]
    return np.concatenate([p.reshape(p.shape[0], -1) for p in parts], axis=-1)


class A2C2Corrector:
    """`vlash.runtime.interfaces.Corrector` around a trained head: base action + residual."""

    def __init__(self, head: A2C2Head, meta: A2C2Meta):
        self.head = head.eval()
        self.meta = meta

    @property
    def config(self) -> A2C2Config:
        return self.meta.config

    def correct(self, inp: CorrectionInput) -> np.ndarray:
        cfg = self.config
        chunk = np.asarray(inp.chunk, dtype=np.float64)
        if chunk.shape[1:] != (cfg.horizon, cfg.action_dim):
            raise ValueError(
                f"the A2C2 head was trained on chunks [H, A] = {[cfg.horizon, cfg.action_dim]}, "
                f"got {list(chunk.shape[1:])}"
            )
        obs = obs_vector(inp.observation, cfg.obs_keys)
        chunk_obs = obs_vector(inp.chunk_observation, cfg.obs_keys)
        if len(chunk) <= NUMPY_MAX_BATCH:
            residual = self.head.numpy_residual(obs, chunk_obs, chunk, inp.index)
        else:
            index = torch.full((chunk.shape[0],), inp.index, dtype=torch.int64)
            o, co, ch = (torch.as_tensor(x, dtype=torch.float32) for x in (obs, chunk_obs, chunk))
            with torch_threads(1), torch.inference_mode():
                residual = self.head.residual(o, co, ch, index).double().numpy()
        return chunk[:, inp.index] + residual


def time_per_tick(corrector: A2C2Corrector, batch: int = 1, n: int = 2000) -> dict[str, float]:
    """The head's cost on the tick budget: `n` corrections of a `batch`-env tick (random
    inputs of the trained shapes), after 50 warm-up calls; p50 / p99 in milliseconds."""
    import time

    cfg = corrector.config
    rng = np.random.default_rng(0)
    # the widths per key are not stored, only their sum (the head concatenates them)
    widths = [cfg.obs_dim - (len(cfg.obs_keys) - 1)] + [1] * (len(cfg.obs_keys) - 1)

    def obs() -> dict[str, np.ndarray]:
        return {k: rng.normal(size=(batch, w)) for k, w in zip(cfg.obs_keys, widths, strict=True)}

    chunk = rng.normal(size=(batch, cfg.horizon, cfg.action_dim))
    inputs = [CorrectionInput(obs(), chunk, i % cfg.horizon, obs()) for i in range(64)]
    times = []
    for i in range(n + 50):
        t0 = time.perf_counter()
        corrector.correct(inputs[i % len(inputs)])
        times.append(time.perf_counter() - t0)
    ms = np.array(times[50:]) * 1e3
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "batch": batch,
        "n": n,
    }


def save(head: A2C2Head, meta: A2C2Meta, directory: str | Path) -> Path:
    from safetensors.torch import save_file

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in head.state_dict().items()}, str(out / WEIGHTS))
    (out / META).write_text(json.dumps(asdict(meta), indent=2) + "\n")
    return out


def is_corrector(path: str | Path) -> bool:
    p = Path(path)
    return (p / WEIGHTS).is_file() and (p / META).is_file()


def read_meta(path: str | Path) -> A2C2Meta:
    raw = json.loads((Path(path) / META).read_text())
    if raw.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: A2C2 format_version {raw.get('format_version')!r} is not supported "
            f"(valid: {FORMAT_VERSION})"
        )
    cfg = raw.pop("config")
    cfg["obs_keys"] = tuple(cfg["obs_keys"])
    return A2C2Meta(config=A2C2Config(**cfg), **raw)


def load(path: str | Path) -> A2C2Corrector:
    """The corrector saved at `path` (a directory with a2c2.json and a2c2.safetensors)."""
    from safetensors.torch import load_file

    p = Path(path)
    if not is_corrector(p):
        raise FileNotFoundError(f"{p} is not an A2C2 corrector (needs {META} and {WEIGHTS})")
    meta = read_meta(p)
    head = A2C2Head(meta.config)
    head.load_state_dict(load_file(str(p / WEIGHTS)))
    return A2C2Corrector(head, meta)
