"""The RTC paper's chunking flow policy for state-based tasks: an MLP-Mixer over the H
action tokens, conditioned on the observation vector, trained by flow matching.

    observation.state (+ observation.environment_state) --MLP--> c
    x_t [B, H, A] --linear + position--> tokens [B, H, D]
    4 x MixerBlock(tokens | c + time(t))  (token-mixing MLP over H, channel MLP over D,
                                           both modulated by c, adaLN-style)
    --> velocity [B, H, A]

Sampling is 5 Euler steps (`vlash.core.flow`); with an `RTCGuidance` the policy inpaints
the frozen prefix by guided sampling with the real VJP, or by BID (`vlash.core.rtc`).
Training is `vlash train` with policy.type=flow_mixer (`vlash.training`), optionally with
VLASH's offset augmentation (state and chunk `d ~ U{0..max_offset}` ticks after the
observation, `vlash.data.offsets`); checkpoints are `vlash.policies.pretrained`'s format.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn

from vlash.core import features as _features
from vlash.core import flow as _flow
from vlash.core import rtc as _rtc
from vlash.core.action_space import ActionSpace
from vlash.core.normalize import FeatureStats, Normalizer
from vlash.runtime.interfaces import Observation, RTCGuidance


@dataclass(frozen=True)
class FlowMixerConfig:
    state_dim: int = 2
    env_dim: int = 4
    """Size of ``observation.environment_state`` (0: the policy sees the robot state only)."""
    action_dim: int = 2
    horizon: int = 8
    width: int = 128
    num_blocks: int = 4
    token_hidden: int = 32
    channel_hidden: int = 256
    num_steps: int = 5
    rtc_method: Literal["guided", "bid"] = "guided"
    beta: float = 5.0
    bid_samples: int = 16
    num_threads: int | None = 1
    """torch intra-op threads while this policy runs (restored after). The model is tiny:
    on a busy CPU, thread synchronization costs 10-30x more than the math. None: leave."""


class MixerBlock(nn.Module):
    """Token mixing across the H chunk positions, then channel mixing, each pre-normed and
    modulated (scale, shift, gate) by the conditioning vector."""

    def __init__(self, cfg: FlowMixerConfig):
        super().__init__()
        d = cfg.width
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False)
        self.token_mlp = nn.Sequential(
            nn.Linear(cfg.horizon, cfg.token_hidden),
            nn.GELU(),
            nn.Linear(cfg.token_hidden, cfg.horizon),
        )
        self.channel_mlp = nn.Sequential(
            nn.Linear(d, cfg.channel_hidden), nn.GELU(), nn.Linear(cfg.channel_hidden, d)
        )
        self.modulation = nn.Linear(d, 6 * d)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(self, x: Tensor, c: Tensor) -> Tensor:
        s1, b1, g1, s2, b2, g2 = self.modulation(c)[:, None].chunk(6, dim=-1)
        h = self.norm1(x) * (1 + s1) + b1
        x = x + (1 + g1) * self.token_mlp(h.transpose(1, 2)).transpose(1, 2)
        h = self.norm2(x) * (1 + s2) + b2
        return x + (1 + g2) * self.channel_mlp(h)


class FlowMixer(nn.Module):
    """v(x_t, t | observation vector): [B, H, A], [B], [B, O] -> [B, H, A]."""

    def __init__(self, cfg: FlowMixerConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.width
        self.action_in = nn.Linear(cfg.action_dim, d)
        self.position = nn.Parameter(0.02 * torch.randn(cfg.horizon, d))
        obs_dim = cfg.state_dim + cfg.env_dim
        self.obs_mlp = nn.Sequential(nn.Linear(obs_dim, d), nn.SiLU(), nn.Linear(d, d))
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(MixerBlock(cfg) for _ in range(cfg.num_blocks))
        self.norm_out = nn.LayerNorm(d)
        self.action_out = nn.Linear(d, cfg.action_dim)

    def forward(self, x_t: Tensor, t: Tensor, obs: Tensor) -> Tensor:
        c = self.obs_mlp(obs) + self.time_mlp(_flow.time_embedding(t, self.cfg.width).to(obs.dtype))
        c = nn.functional.silu(c)
        x = self.action_in(x_t) + self.position
        for block in self.blocks:
            x = block(x, c)
        return self.action_out(self.norm_out(x))


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Temporarily run torch with `n` intra-op threads (None: unchanged)."""
    if n is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


OBS = "observation"
"""Normalizer key of the policy's input vector: observation.state (+ environment_state)."""
STD_FLOOR = 1e-3
"""The flow mixer divides by max(std, 1e-3), with no epsilon."""


def fit_normalizer(obs: np.ndarray, actions: np.ndarray) -> Normalizer:
    """The flow mixer's normalizer for obs vectors [N, O] and actions [N, A]."""
    return Normalizer.fit({OBS: obs, _features.ACTION: actions}, eps=0.0, std_floor=STD_FLOOR)


def identity_normalizer(cfg: FlowMixerConfig) -> Normalizer:
    """Zero mean, unit std (a placeholder until a checkpoint's statistics are loaded)."""
    return Normalizer.identity(
        {OBS: cfg.state_dim + cfg.env_dim, _features.ACTION: cfg.action_dim}, eps=0.0
    )


_BUFFERS = {
    "obs_mean": (OBS, "mean"),
    "obs_std": (OBS, "std"),
    "action_mean": (_features.ACTION, "mean"),
    "action_std": (_features.ACTION, "std"),
}
"""State-dict buffer -> (normalizer key, statistic): checkpoints carry the statistics here."""


class FlowMixerPolicy(nn.Module):
    """ChunkPolicy around `FlowMixer` (numpy in, numpy out, normalization inside).

    normalizer: keys `OBS` and ``action`` with eps 0 (`fit_normalizer`). Its statistics are
    held as float32 buffers (obs_mean, obs_std, action_mean, action_std) so that they travel
    in the state dict; `normalizer` reads them back."""

    def __init__(
        self,
        cfg: FlowMixerConfig,
        action_space: ActionSpace,
        normalizer: Normalizer,
        seed: int = 0,
    ):
        super().__init__()
        if action_space.action_dim != cfg.action_dim:
            raise ValueError(
                f"action space has {action_space.action_dim} dims, config {cfg.action_dim}"
            )
        if normalizer.eps != 0.0:
            raise ValueError(f"the flow mixer normalizes with eps 0, got {normalizer.eps}")
        self.cfg = cfg
        self.model = FlowMixer(cfg)
        self._action_space = action_space
        for name, (key, stat) in _BUFFERS.items():
            value = getattr(normalizer.features[key], stat)
            self.register_buffer(name, torch.as_tensor(value, dtype=torch.float32))
        self.generator = torch.Generator().manual_seed(seed)

    @property
    def normalizer(self) -> Normalizer:
        """The normalizer over the current buffers (a loaded state dict replaces them)."""

        def arr(name: str) -> np.ndarray:
            return getattr(self, name).detach().cpu().numpy()

        return Normalizer(
            {
                OBS: FeatureStats(arr("obs_mean"), arr("obs_std")),
                _features.ACTION: FeatureStats(arr("action_mean"), arr("action_std")),
            },
            eps=0.0,
        )

    # ---- ChunkPolicy -------------------------------------------------------------------
    @property
    def horizon(self) -> int:
        return self.cfg.horizon

    @property
    def action_space(self) -> ActionSpace:
        return self._action_space

    @property
    def supports_rtc(self) -> bool:
        return True

    def obs_vector(self, observation: Observation) -> Tensor:
        parts = [np.asarray(observation[_features.STATE], dtype=np.float32)]
        if self.cfg.env_dim:
            parts.append(np.asarray(observation[_features.ENV_STATE], dtype=np.float32))
        return torch.as_tensor(np.concatenate(parts, axis=-1))

    def infer(self, observation: Observation, rtc: RTCGuidance | None = None) -> np.ndarray:
        with torch_threads(self.cfg.num_threads), torch.no_grad():
            return self._infer(observation, rtc)

    def _infer(self, observation: Observation, rtc: RTCGuidance | None) -> np.ndarray:
        norm = self.normalizer
        obs = norm.normalize(OBS, self.obs_vector(observation))
        b, cfg = obs.shape[0], self.cfg

        def velocity(x: Tensor, t: Tensor) -> Tensor:
            return self.model(x, t, obs)

        def noise() -> Tensor:
            return torch.randn(b, cfg.horizon, cfg.action_dim, generator=self.generator)

        if rtc is None:
            x = _flow.euler_sample(velocity, noise(), cfg.num_steps)
        else:
            w = torch.as_tensor(
                _rtc.prefix_weights(cfg.horizon, rtc.delay, rtc.execution_horizon, rtc.num_valid),
                dtype=torch.float32,
            )
            prev = torch.as_tensor(np.asarray(rtc.prev_actions), dtype=torch.float32)
            target = norm.normalize(_features.ACTION, prev)
            if cfg.rtc_method == "guided":
                x = _rtc.guided_sample(velocity, noise(), target, w, cfg.num_steps, cfg.beta)
            else:
                x = _rtc.bid_sample(
                    lambda: _flow.euler_sample(velocity, noise(), cfg.num_steps),
                    target,
                    w,
                    cfg.bid_samples,
                )
        return norm.unnormalize(_features.ACTION, x).double().numpy()

    # ---- training ----------------------------------------------------------------------
    def loss(self, obs: Tensor, actions: Tensor, is_pad: Tensor | None = None) -> Tensor:
        """Flow-matching loss on raw (unnormalized) obs [B, O] and chunks [B, H, A]."""
        norm = self.normalizer
        obs = norm.normalize(OBS, obs)

        def velocity(x: Tensor, t: Tensor) -> Tensor:
            return self.model(x, t, obs)

        a = norm.normalize(_features.ACTION, actions)
        out = _flow.flow_matching_loss(velocity, a, generator=self.generator, action_is_pad=is_pad)
        return out.loss
