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
import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn

from vlash.core import features as _features
from vlash.core import flow as _flow
from vlash.core import rtc as _rtc
from vlash.core import rtc_train as _rtc_train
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
    rtc_mask: _rtc.RTCMask = "soft"
    """Prefix weights under RTC guidance (and BID's distance): soft (PI's exponential ramp)
    or hard (1 on the frozen prefix, 0 after); `vlash.core.rtc.mask_weights`."""
    beta: float = 5.0
    bid_samples: int = 16
    bid_norm: _rtc.BIDNorm = "l2"
    """BID's distance to the previous chunk: l2 (PI's) or squared."""
    num_threads: int | None = 1
    """torch intra-op threads while this policy runs (restored after). The model is tiny:
    on a busy CPU, thread synchronization costs 10-30x more than the math. None: leave."""
    max_prefix: int = 0
    """Training-time RTC (`vlash.core.rtc_train`): the longest clean action prefix the model
    was trained to condition on (0: none; the policy then refuses prefixes)."""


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
        """c: [B, d] (one flow time per chunk) or [B, H, d] (per token: training-time RTC)."""
        m = self.modulation(c)
        s1, b1, g1, s2, b2, g2 = (m[:, None] if m.dim() == 2 else m).chunk(6, dim=-1)
        h = self.norm1(x) * (1 + s1) + b1
        x = x + (1 + g1) * self.token_mlp(h.transpose(1, 2)).transpose(1, 2)
        h = self.norm2(x) * (1 + s2) + b2
        return x + (1 + g2) * self.channel_mlp(h)


def _erf(x: np.ndarray) -> np.ndarray:
    """erf to 1.5e-7 (Abramowitz & Stegun 7.1.26), float32 in, float32 out."""
    sign = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    poly = t * (
        0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))
    )
    return sign * (1.0 - poly * np.exp(-a * a))


@functools.cache
def _erf_impl() -> Callable[[np.ndarray], np.ndarray]:
    # scipy's erf is ~8x faster than the polynomial; both match torch's GELU in float32.
    # Imported on first use: scipy.special adds ~0.6 s to every command's start-up.
    try:
        from scipy.special import erf
    except ImportError:  # pragma: no cover - scipy comes with LeRobot's dependencies
        return _erf
    return erf


def _fast_erf(x: np.ndarray) -> np.ndarray:
    return _erf_impl()(x)


def _lin(m: nn.Module) -> nn.Linear:
    assert isinstance(m, nn.Linear)
    return m


def _blocks(model: FlowMixer) -> list[MixerBlock]:
    return [b for b in model.blocks if isinstance(b, MixerBlock)]


def _silu(x: np.ndarray) -> np.ndarray:
    # exp(-x) overflows to inf for very negative x, where x / inf = -0 is the right limit
    with np.errstate(over="ignore"):
        return x / (1.0 + np.exp(-x))


def _layer_norm(x: np.ndarray, mean: np.ndarray, eps: float = 1e-5) -> np.ndarray:
    """LayerNorm without affine; `mean`: [d, 1] filled with 1/d (means as matmuls)."""
    c = x - x @ mean
    return c / np.sqrt((c * c) @ mean + np.float32(eps))


_ONE_PLUS = np.array([1, 0, 1, 1, 0, 1], dtype=np.float32)[:, None, None, None]
"""Added to the modulation's (scale, shift, gate) x 2: the blocks use 1 + scale, 1 + gate."""


class _NumpyEuler:
    """`FlowMixer.euler_sample` for small batches in numpy float32: the same ops, without
    torch's per-op dispatch (~5-12 us per op at this size, ~1 us in numpy), which is what a
    batch-1 call of this model costs. Built from the weights it is handed (a snapshot)."""

    def __init__(self, model: FlowMixer):
        def a(t: Tensor) -> np.ndarray:
            return t.detach().cpu().float().numpy().copy()

        self.width = model.cfg.width
        self.mean = np.full((model.cfg.width, 1), 1.0 / model.cfg.width, dtype=np.float32)
        self.action_in = (a(model.action_in.weight).T.copy(), a(model.action_in.bias))
        self.position = a(model.position)
        # GELU(u) = 0.5 u (1 + erf(u / sqrt 2)): each MLP's first layer is pre-scaled by
        # 1 / sqrt 2 (it yields z = u / sqrt 2) and its second by sqrt 2 / 2, so the kernel
        # computes z + z erf(z): three ops.
        r = np.float32(0.7071067811865476)
        self.blocks = [
            (
                a(_lin(b.token_mlp[0]).weight) * r,
                a(_lin(b.token_mlp[0]).bias)[:, None] * r,
                a(_lin(b.token_mlp[2]).weight) * r,
                a(_lin(b.token_mlp[2]).bias)[:, None],
                np.ascontiguousarray(a(_lin(b.channel_mlp[0]).weight).T * r),
                a(_lin(b.channel_mlp[0]).bias) * r,
                np.ascontiguousarray(a(_lin(b.channel_mlp[2]).weight).T * r),
                a(_lin(b.channel_mlp[2]).bias),
            )
            for b in _blocks(model)
        ]
        self.norm_out = (a(model.norm_out.weight), a(model.norm_out.bias))
        self.action_out = (a(model.action_out.weight).T.copy(), a(model.action_out.bias))
        self.obs_mlp = (
            a(_lin(model.obs_mlp[0]).weight).T.copy(),
            a(_lin(model.obs_mlp[0]).bias),
            a(_lin(model.obs_mlp[2]).weight).T.copy(),
            a(_lin(model.obs_mlp[2]).bias),
        )
        self.modulation = (
            np.ascontiguousarray(
                np.concatenate([a(b.modulation.weight) for b in _blocks(model)]).T
            ),
            np.concatenate([a(b.modulation.bias) for b in _blocks(model)]),
        )
        self.time: dict[int, np.ndarray] = {}
        """num_steps -> the time MLP's output at each step of the schedule [S, d]."""
        self.time_clean: np.ndarray | None = None
        """The time MLP's output at t = 1 [1, d] (clean prefix tokens, training-time RTC)."""

    def modulations(
        self, obs: np.ndarray, num_steps: int, time: np.ndarray | None = None
    ) -> np.ndarray:
        """`FlowMixer.modulations` in numpy ([B, O] -> [B, S, nb, 6, 1, d]); `time` [S, d]
        replaces the schedule's time MLP outputs (e.g. `time_clean`)."""
        temb = self.time[num_steps] if time is None else time
        w0, b0, w2, b2 = self.obs_mlp
        e = _silu(obs @ w0 + b0) @ w2 + b2
        c = _silu(e[:, None] + temb[None])
        out = c @ self.modulation[0] + self.modulation[1]
        return out.reshape(obs.shape[0], temb.shape[0], len(self.blocks), 6, 1, self.width)

    def __call__(
        self,
        noise: np.ndarray,
        mods: np.ndarray,
        num_steps: int,
        prefix: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """noise [B, H, A]; mods [B, S, nb, 6, 1, d] (the blocks' modulation per step).
        prefix: (clean actions [B, H, A], mask [B, H] bool, their modulation at t = 1
        [B, 1, nb, 6, 1, d]): `flow.euler_sample_prefix` (masked tokens held clean)."""
        dt = np.float32(1.0 / num_steps)
        w_in, b_in = self.action_in
        mean = self.mean
        # [S, nb, 6, B, 1, d], with 1 added to the scales and gates
        m = np.ascontiguousarray(np.moveaxis(mods, 0, 3)) + _ONE_PLUS
        x: np.ndarray = noise
        step: np.floating | np.ndarray = dt
        if prefix is not None:  # per-token modulation; dt on the postfix only (x_prefix fixed)
            clean, mask, clean_mods = prefix
            keep = mask[..., None]  # [B, H, 1]
            mc = np.moveaxis(clean_mods, 0, 3) + _ONE_PLUS  # [1, nb, 6, B, 1, d]
            m = np.where(keep, mc, m)  # [S, nb, 6, B, H, d]
            x = np.where(keep, clean, noise)
            step = np.where(keep, np.float32(0.0), dt)
        for i in range(num_steps):
            h_x = x @ w_in + b_in + self.position
            for j, (tw1, tb1, tw2, tb2, cw1, cb1, cw2, cb2) in enumerate(self.blocks):
                s1, b1, g1, s2, b2, g2 = m[i, j]  # [B, 1 or H, d] each
                h = _layer_norm(h_x, mean) * s1 + b1
                z = tw1 @ h + tb1
                h_x = h_x + g1 * (tw2 @ (z + z * _fast_erf(z)) + tb2)
                h = _layer_norm(h_x, mean) * s2 + b2
                z = h @ cw1 + cb1
                h_x = h_x + g2 * ((z + z * _fast_erf(z)) @ cw2 + cb2)
            out = _layer_norm(h_x, mean) * self.norm_out[0] + self.norm_out[1]
            x = x + step * (out @ self.action_out[0] + self.action_out[1])
        return x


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
        """t: [B] (one time per chunk) or [B, H] (per token: each token's modulation carries
        its own time; equal times give the per-chunk result up to float rounding)."""
        e = self.obs_mlp(obs)
        temb = self.time_mlp(_flow.time_embedding(t, self.cfg.width).to(obs.dtype))
        c = nn.functional.silu((e[:, None] if t.dim() == 2 else e) + temb)
        x = self.action_in(x_t) + self.position
        for block in self.blocks:
            x = block(x, c)
        return self.action_out(self.norm_out(x))

    def modulations(self, obs: Tensor, num_steps: int, dtype: torch.dtype) -> Tensor:
        """Every block's modulation at every step of the fixed Euler schedule, in one matmul:
        [B, S, num_blocks, 6, 1, d] (scale, shift, gate for the token then the channel MLP)."""
        d, nb = self.cfg.width, len(self.blocks)
        times = torch.arange(num_steps, dtype=dtype) * (1.0 / num_steps)  # euler_sample's t
        temb = self.time_mlp(_flow.time_embedding(times, d).to(obs.dtype))  # [S, d]
        c = nn.functional.silu(self.obs_mlp(obs)[:, None] + temb[None])  # [B, S, d]
        w = torch.cat([b.modulation.weight for b in _blocks(self)])  # [nb*6d, d]
        bias = torch.cat([b.modulation.bias for b in _blocks(self)])
        return nn.functional.linear(c, w, bias).view(c.shape[0], num_steps, nb, 6, 1, d)

    def numpy_sample(
        self,
        noise: Tensor,
        obs: Tensor,
        num_steps: int,
        prefix: Tensor | None = None,
        prefix_mask: Tensor | None = None,
    ) -> Tensor:
        """`euler_sample` through `_NumpyEuler` (rebuilt when a weight changed in place:
        an optimizer step or load_state_dict); with `prefix` [B, H, A] and `prefix_mask`
        [B, H], `flow.euler_sample_prefix` (training-time RTC) at the same cost."""
        cached = getattr(self, "_numpy_kernel", None)
        params = cached[0] if cached is not None else list(self.parameters())
        version = tuple(p._version for p in params)
        if cached is None or cached[1] != version:
            cached = (list(self.parameters()), version, _NumpyEuler(self))
            object.__setattr__(self, "_numpy_kernel", cached)
        kernel = cached[2]
        if num_steps not in kernel.time:
            times = torch.arange(num_steps, dtype=noise.dtype) * (1.0 / num_steps)
            temb = _flow.time_embedding(times, self.cfg.width).to(obs.dtype)
            kernel.time[num_steps] = self.time_mlp(temb).detach().numpy().copy()
        o = obs.detach().numpy()
        if prefix is None or prefix_mask is None:
            mods = kernel.modulations(o, num_steps)
            return torch.from_numpy(kernel(noise.numpy(), mods, num_steps))
        if kernel.time_clean is None:
            temb = _flow.time_embedding(torch.ones(1, dtype=noise.dtype), self.cfg.width)
            kernel.time_clean = self.time_mlp(temb.to(obs.dtype)).detach().numpy().copy()
        # the schedule's modulations and the clean tokens' (t = 1) in one pass
        both = np.concatenate([kernel.time[num_steps], kernel.time_clean])
        mods = kernel.modulations(o, num_steps, both)
        mask = prefix_mask.bool().expand(noise.shape[:-1]).numpy()
        clean = prefix.detach().numpy().astype(np.float32)
        return torch.from_numpy(
            kernel(
                noise.numpy(), mods[:, :num_steps], num_steps, (clean, mask, mods[:, num_steps:])
            )
        )

    def euler_sample(self, noise: Tensor, obs: Tensor, num_steps: int) -> Tensor:
        """`vlash.core.flow.euler_sample` of this velocity field, fused for inference: the
        observation embedding is computed once, the time embeddings of the fixed schedule and
        every block's modulation for every step in one matmul each, and the blocks run as
        plain functional ops (no module dispatch). Equal to the reference up to float
        rounding; at batch 1 on one CPU thread ~3x faster (torch's per-op overhead dominates
        the math of this 116 k-parameter model)."""
        if num_steps < 1:
            raise ValueError("num_steps must be >= 1")
        F = nn.functional
        d = self.cfg.width
        dt = 1.0 / num_steps
        mods = self.modulations(obs, num_steps, noise.dtype)
        one_plus = mods.clone()
        for k in (0, 2, 3, 5):  # (1 + scale), (1 + gate)
            one_plus[:, :, :, k] += 1
        blocks = [
            (
                _lin(b.token_mlp[0]).weight,
                _lin(b.token_mlp[0]).bias,
                _lin(b.token_mlp[2]).weight,
                _lin(b.token_mlp[2]).bias,
                _lin(b.channel_mlp[0]).weight,
                _lin(b.channel_mlp[0]).bias,
                _lin(b.channel_mlp[2]).weight,
                _lin(b.channel_mlp[2]).bias,
            )
            for b in _blocks(self)
        ]
        pos = self.position
        x = noise
        for i in range(num_steps):
            h_x = F.linear(x, self.action_in.weight, self.action_in.bias) + pos
            for j, (tw1, tb1, tw2, tb2, cw1, cb1, cw2, cb2) in enumerate(blocks):
                m = one_plus[:, i, j]  # [B, 6, 1, d]
                h = torch.addcmul(mods[:, i, j, 1], F.layer_norm(h_x, (d,)), m[:, 0])
                tok = F.linear(F.gelu(F.linear(h.transpose(1, 2), tw1, tb1)), tw2, tb2)
                h_x = torch.addcmul(h_x, m[:, 2], tok.transpose(1, 2))
                h = torch.addcmul(mods[:, i, j, 4], F.layer_norm(h_x, (d,)), m[:, 3])
                h_x = torch.addcmul(h_x, m[:, 5], F.linear(F.gelu(F.linear(h, cw1, cb1)), cw2, cb2))
            out = self.norm_out(h_x)
            x = x + dt * F.linear(out, self.action_out.weight, self.action_out.bias)
        return x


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


NUMPY_MAX_BATCH = 8
"""Up to this batch size an inference without RTC runs the numpy kernel (`_NumpyEuler`):
torch's per-op overhead dominates there; above it, torch (its threads, its BLAS)."""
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

    @property
    def supports_prefix(self) -> bool:
        """Trained with training-time RTC (cfg.max_prefix > 0): takes RTCGuidance(use="prefix")."""
        return self.cfg.max_prefix > 0

    def obs_vector(self, observation: Observation) -> Tensor:
        parts = [np.asarray(observation[_features.STATE], dtype=np.float32)]
        if self.cfg.env_dim:
            parts.append(np.asarray(observation[_features.ENV_STATE], dtype=np.float32))
        return torch.as_tensor(np.concatenate(parts, axis=-1))

    def infer(self, observation: Observation, rtc: RTCGuidance | None = None) -> np.ndarray:
        if rtc is not None and rtc.use == "prefix" and not self.supports_prefix:
            raise ValueError(
                "this flow mixer was not trained with training-time RTC (max_prefix = 0): "
                "it cannot condition on an action prefix"
            )
        if rtc is None or rtc.use == "prefix":  # no autograd needed anywhere: inference mode
            with torch_threads(self.cfg.num_threads), torch.inference_mode():
                return self._infer(observation, rtc)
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

        if rtc is None and b <= NUMPY_MAX_BATCH:
            x = self.model.numpy_sample(noise(), obs, cfg.num_steps)
        elif rtc is None:
            x = self.model.euler_sample(noise(), obs, cfg.num_steps)
        elif rtc.use == "prefix":  # training-time RTC: the pending actions, clean, at t = 1
            d = _rtc_train.prefix_length(rtc.delay, rtc.num_valid, cfg.max_prefix)
            prev = torch.as_tensor(np.asarray(rtc.prev_actions), dtype=torch.float32)
            clean = norm.normalize(_features.ACTION, prev)
            mask = torch.from_numpy(np.tile(np.arange(cfg.horizon) < d, (b, 1)))
            if b <= NUMPY_MAX_BATCH:
                x = self.model.numpy_sample(noise(), obs, cfg.num_steps, clean, mask)
            else:
                x = _flow.euler_sample_prefix(velocity, noise(), cfg.num_steps, clean, mask)
        else:
            w = torch.as_tensor(
                _rtc.mask_weights(
                    cfg.rtc_mask, cfg.horizon, rtc.delay, rtc.execution_horizon, rtc.num_valid
                ),
                dtype=torch.float32,
            )
            prev = torch.as_tensor(np.asarray(rtc.prev_actions), dtype=torch.float32)
            target = norm.normalize(_features.ACTION, prev)
            if cfg.rtc_method == "guided":
                x = _rtc.guided_sample(velocity, noise(), target, w, cfg.num_steps, cfg.beta)
            else:  # BID: every candidate in one batched sample, the observation repeated
                n, shape = cfg.bid_samples, (cfg.horizon, cfg.action_dim)
                draws = torch.randn(n * b, *shape, generator=self.generator)
                if n * b <= NUMPY_MAX_BATCH:
                    cands = self.model.numpy_sample(draws, obs.repeat(n, 1), cfg.num_steps)
                else:
                    cands = self.model.euler_sample(draws, obs.repeat(n, 1), cfg.num_steps)
                x = _rtc.bid_select(cands.view(n, b, *shape), target, w, cfg.bid_norm)
        return norm.unnormalize(_features.ACTION, x).double().numpy()

    # ---- training ----------------------------------------------------------------------
    def loss(
        self,
        obs: Tensor,
        actions: Tensor,
        is_pad: Tensor | None = None,
        prefix_len: Tensor | None = None,
    ) -> Tensor:
        """Flow-matching loss on raw (unnormalized) obs [B, O] and chunks [B, H, A].
        prefix_len [B] (training-time RTC): the first d actions of each chunk are given
        clean at t = 1 and carry no loss (`flow.flow_matching_loss(prefix_mask=...)`)."""
        norm = self.normalizer
        obs = norm.normalize(OBS, obs)

        def velocity(x: Tensor, t: Tensor) -> Tensor:
            return self.model(x, t, obs)

        a = norm.normalize(_features.ACTION, actions)
        mask = None if prefix_len is None else _rtc_train.prefix_mask(prefix_len, self.cfg.horizon)
        out = _flow.flow_matching_loss(
            velocity, a, generator=self.generator, action_is_pad=is_pad, prefix_mask=mask
        )
        return out.loss
