"""A small vision-language-action flow policy that trains and runs on a CPU.

pi0 in miniature: a patch encoder turns each camera image into image tokens, a byte
tokenizer turns the task into language tokens (together: the observation prefix), and each
suffix branch is one state token followed by H noisy action tokens carrying the flow time.
One transformer attends over ``[prefix | branch_0 | ... | branch_N-1]`` with the packing
mask of `vlash.core.packing`, so shared-observation training (N = Delta_max + 1 branches
per observation) and plain training (N = 1) are the same forward. Sampling encodes the
prefix once, caches its keys/values, and integrates the flow with Euler steps.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vlash.core import features as _features
from vlash.core import flow as _flow
from vlash.core import images as _images
from vlash.core import packing as _packing
from vlash.core import rtc_train as _rtc_train
from vlash.core.action_space import ActionSpace
from vlash.core.normalize import Normalizer
from vlash.runtime.interfaces import Observation, RTCGuidance


@dataclass(frozen=True)
class SmallVLAConfig:
    """Sizes of the small VLA. attention: "packed" skips masked blocks (fast), "mask" runs
    SDPA with the boolean block mask (the reference path; both give the same result)."""

    state_dim: int = 2
    action_dim: int = 2
    horizon: int = 8
    num_cameras: int = 1
    image_size: int = 32
    patch_size: int = 8
    max_text_len: int = 16
    width: int = 64
    depth: int = 2
    heads: int = 4
    mlp_ratio: int = 4
    num_steps: int = 10
    max_positions: int = 1024
    attention: Literal["packed", "mask"] = "packed"
    encoder: Literal["patch", "conv", "keypoints"] = "patch"
    """Image encoder: "patch" = one linear patch embedding (ViT's); "conv" = a 3x3
    convolution (`stem_channels`, GELU) before it, so objects a pixel or two wide (a puck
    and its motion trail at 32 px) are detected before they are pooled into a patch;
    "keypoints" = two 3x3 convolutions, then the patches plus `keypoints` spatial-softmax
    tokens per camera (Levine et al. 2016; robomimic's and Diffusion Policy's image head):
    each is the expected pixel position of one learned feature map, so where a small object
    is reaches the transformer as coordinates with sub-patch precision (a cube a few pixels
    wide, to be grasped within a centimetre)."""
    stem_channels: int = 32
    keypoints: int = 16
    """Spatial-softmax tokens per camera (encoder "keypoints" only)."""
    max_prefix: int = 0
    """Training-time RTC (`vlash.core.rtc_train`): the longest clean action prefix the model
    was trained to condition on (0: none; the policy then refuses prefixes)."""

    @property
    def num_image_tokens(self) -> int:
        extra = self.keypoints if self.encoder == "keypoints" else 0
        return self.num_cameras * ((self.image_size // self.patch_size) ** 2 + extra)

    @property
    def prefix_len(self) -> int:
        return self.num_image_tokens + self.max_text_len

    @property
    def branch_len(self) -> int:
        return 1 + self.horizon


class ByteTokenizer:
    """UTF-8 bytes + 1 (0 is padding), truncated or padded to max_len. Dependency-free."""

    vocab_size = 257

    def __init__(self, max_len: int):
        self.max_len = max_len

    def __call__(self, texts: Sequence[str]) -> tuple[Tensor, Tensor]:
        ids = torch.zeros(len(texts), self.max_len, dtype=torch.long)
        for i, text in enumerate(texts):
            b = list(text.encode("utf-8"))[: self.max_len]
            ids[i, : len(b)] = torch.tensor(b, dtype=torch.long) + 1
        return ids, ids > 0


AttnFn = Callable[[int, Tensor, Tensor, Tensor], Tensor]
"""(layer, q, k, v) -> attention output, all [B, heads, L, Dh]."""


class Block(nn.Module):
    """Pre-LayerNorm transformer block whose attention is supplied by the caller."""

    def __init__(self, width: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.heads = heads
        self.ln1, self.ln2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.mlp = nn.Sequential(
            nn.Linear(width, mlp_ratio * width), nn.GELU(), nn.Linear(mlp_ratio * width, width)
        )

    def forward(self, x: Tensor, layer: int, attn: AttnFn) -> Tensor:
        b, L, d = x.shape
        q, k, v = (
            self.qkv(self.ln1(x))
            .reshape(b, L, 3, self.heads, d // self.heads)
            .permute(2, 0, 3, 1, 4)
        )
        a = attn(layer, q, k, v).transpose(1, 2).reshape(b, L, d)
        x = x + self.proj(a)
        return x + self.mlp(self.ln2(x))


class SpatialSoftmax(nn.Module):
    """Feature maps [B, C, h, w] -> K keypoints [B, K, 2]: a 1x1 convolution to K maps, a
    softmax over each map's pixels (learned temperature), the expected (y, x) in [-1, 1]."""

    def __init__(self, channels: int, keypoints: int):
        super().__init__()
        self.proj = nn.Conv2d(channels, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, feats: Tensor) -> Tensor:
        maps = self.proj(feats)
        b, k, h, w = maps.shape
        attn = torch.softmax(maps.flatten(2) / self.log_temperature.exp(), dim=-1)  # [B, K, hw]
        ys = torch.linspace(-1.0, 1.0, h, device=feats.device, dtype=feats.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=feats.device, dtype=feats.dtype)
        grid = torch.stack(torch.meshgrid(ys, xs, indexing="ij"), dim=-1).reshape(h * w, 2)
        return attn @ grid


class SmallVLA(nn.Module):
    """The network. Inputs are already normalized; see `SmallVLAPolicy` for raw observations."""

    def __init__(self, config: SmallVLAConfig):
        super().__init__()
        c = self.config = config
        if c.width % c.heads or (c.width // c.heads) % 2:
            raise ValueError("width must split into an even head dim")
        self.tokenizer = ByteTokenizer(c.max_text_len)
        self.stem: nn.Module = nn.Identity()
        channels = 3
        self.keypoints: SpatialSoftmax | None = None
        if c.encoder == "conv":
            self.stem = nn.Sequential(nn.Conv2d(3, c.stem_channels, 3, padding=1), nn.GELU())
            channels = c.stem_channels
        elif c.encoder == "keypoints":
            self.stem = nn.Sequential(
                nn.Conv2d(3, c.stem_channels, 3, padding=1),
                nn.GELU(),
                nn.Conv2d(c.stem_channels, c.stem_channels, 3, padding=1),
                nn.GELU(),
            )
            channels = c.stem_channels
            self.keypoints = SpatialSoftmax(channels, c.keypoints)
            self.keypoint_in = nn.Linear(2, c.width)
            self.keypoint_id = nn.Parameter(0.02 * torch.randn(c.keypoints, c.width))
            # every state token also gets all keypoints (Diffusion Policy's global
            # conditioning): where the object is sits next to where the arm is
            self.keypoint_state = nn.Linear(2 * c.keypoints * c.num_cameras, c.width)
        elif c.encoder != "patch":
            raise ValueError(
                f"unknown encoder {c.encoder!r}; valid: ['conv', 'keypoints', 'patch']"
            )
        self.patch = nn.Conv2d(channels, c.width, c.patch_size, stride=c.patch_size)
        self.camera = nn.Parameter(torch.zeros(c.num_cameras, 1, c.width))
        self.text = nn.Embedding(ByteTokenizer.vocab_size, c.width)
        self.state_in = nn.Linear(c.state_dim, c.width)
        self.action_in = nn.Linear(c.action_dim, c.width)
        self.action_time = nn.Sequential(
            nn.Linear(2 * c.width, c.width), nn.SiLU(), nn.Linear(c.width, c.width)
        )
        self.pos = nn.Embedding(c.max_positions, c.width)
        self.blocks = nn.ModuleList(Block(c.width, c.heads, c.mlp_ratio) for _ in range(c.depth))
        self.ln_out = nn.LayerNorm(c.width)
        self.action_out = nn.Linear(c.width, c.action_dim)
        nn.init.normal_(self.pos.weight, std=0.02)

    # ---- embeddings ---------------------------------------------------------------------
    def embed_prefix(
        self, images: Tensor, text_ids: Tensor, text_valid: Tensor
    ) -> tuple[Tensor, Tensor]:
        """images [B, cams, 3, h, w] in [0, 1]; text [B, T] -> tokens [B, P, D], valid [B, P]."""
        tokens, valid, _ = self.encode_observation(images, text_ids, text_valid)
        return tokens, valid

    def encode_observation(
        self, images: Tensor, text_ids: Tensor, text_valid: Tensor
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """`embed_prefix` plus the state-token conditioning [B, D] of the "keypoints"
        encoder (None for the others), from one pass of the image stem."""
        b, cams = images.shape[:2]
        if cams != self.config.num_cameras:
            raise ValueError(f"expected {self.config.num_cameras} cameras, got {cams}")
        feats = self.stem(images.flatten(0, 1) * 2.0 - 1.0)
        x = self.patch(feats).flatten(2).transpose(1, 2)
        context = None
        if self.keypoints is not None:
            points = self.keypoints(feats)  # [B*cams, K, 2]
            x = torch.cat([x, self.keypoint_in(points) + self.keypoint_id], dim=1)
            context = self.keypoint_state(points.reshape(b, -1))
        x = (x.reshape(b, cams, -1, x.shape[-1]) + self.camera).flatten(1, 2)
        tokens = torch.cat([x, self.text(text_ids)], dim=1)
        valid = torch.cat(
            [torch.ones(b, x.shape[1], dtype=torch.bool, device=x.device), text_valid], dim=1
        )
        return tokens, valid, context

    def embed_branches(
        self, state: Tensor, x_t: Tensor, t: Tensor, context: Tensor | None = None
    ) -> Tensor:
        """state [B, N, S], noisy actions [B, N, H, A], time [B, N] (per branch) or
        [B, N, H] (per action token: training-time RTC), context [B, D] added to every
        state token (`encode_observation`) -> [B, N, 1 + H, D]."""
        s = self.state_in(state)[:, :, None]
        if context is not None:
            s = s + context[:, None, None]
        a = self.action_in(x_t)
        te = _flow.time_embedding(t, self.config.width)
        te = (te if t.dim() == 3 else te[:, :, None]).expand_as(a)
        a = self.action_time(torch.cat([a, te], dim=-1))
        return torch.cat([s, a], dim=2)

    def _positions(self, layout: _packing.PackedLayout, prefix_valid: Tensor) -> Tensor:
        return self.pos(_packing.position_ids(layout, prefix_valid=prefix_valid))

    # ---- training -----------------------------------------------------------------------
    def velocity(self, prefix: Tensor, prefix_valid: Tensor, branches: Tensor) -> Tensor:
        """Packed forward: prefix [B, P, D], branches [B, N, S, D] -> velocity [B, N, H, A]."""
        layout = _packing.PackedLayout(prefix.shape[1], branches.shape[2], branches.shape[1])
        x = _packing.pack(prefix, branches) + self._positions(layout, prefix_valid)
        if self.config.attention == "packed":

            def attn(_layer: int, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
                return _packing.packed_attention(q, k, v, layout, prefix_valid=prefix_valid)

        else:
            mask = _packing.block_mask(layout, prefix_valid=prefix_valid)[:, None]

            def attn(_layer: int, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
                return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)

        for i, blk in enumerate(self.blocks):
            x = blk(x, i, attn)
        _, out = _packing.unpack(self.ln_out(x), layout)
        return self.action_out(out[:, :, 1:])

    def loss(
        self,
        batch: Mapping[str, Tensor],
        noise: Tensor | None = None,
        time: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> _flow.FlowLoss:
        """Flow-matching loss on a prepared batch (see `prepare_batch`): images, text ids,
        state [B, N, S], actions [B, N, H, A], padding [B, N, H], branch_valid [B, N], and
        for training-time RTC prefix_len [B, N] (those first actions clean at t = 1, no loss).
        Each branch gets its own noise and time; the loss is the mean over valid branches."""
        prefix, pv, context = self.encode_observation(
            batch["images"], batch["text_ids"], batch["text_valid"]
        )

        def velocity_fn(x_t: Tensor, t: Tensor) -> Tensor:
            branches = self.embed_branches(batch[_features.STATE], x_t, t, context)
            return self.velocity(prefix, pv, branches)

        return _flow.flow_matching_loss(
            velocity_fn,
            batch[_features.ACTION],
            noise=noise,
            time=time,
            generator=generator,
            action_is_pad=batch.get("action_is_pad"),
            branch_valid=batch.get("branch_valid"),
            prefix_mask=(
                None
                if _rtc_train.PREFIX_LEN not in batch
                else _rtc_train.prefix_mask(batch[_rtc_train.PREFIX_LEN], self.config.horizon)
            ),
        )

    # ---- sampling -----------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self,
        images: Tensor,
        text_ids: Tensor,
        text_valid: Tensor,
        state: Tensor,
        noise: Tensor | None = None,
        num_steps: int | None = None,
    ) -> Tensor:
        """Normalized actions [B, H, A] for normalized state [B, S]. The prefix is encoded once;
        each Euler step runs only the suffix against the cached prefix keys/values."""
        c = self.config
        velocity_fn = self.velocity_fn(images, text_ids, text_valid, state)
        if noise is None:
            noise = torch.randn(state.shape[0], c.horizon, c.action_dim, device=state.device)
        return _flow.euler_sample(velocity_fn, noise, num_steps or c.num_steps)

    @torch.no_grad()
    def velocity_fn(
        self, images: Tensor, text_ids: Tensor, text_valid: Tensor, state: Tensor
    ) -> _flow.VelocityFn:
        """v(x_t, t) for one observation batch: the prefix is encoded here once (no gradient);
        calls run only the suffix, and are differentiable in x_t (for RTC's VJP)."""
        c = self.config
        b = state.shape[0]
        prefix, pv, context = self.encode_observation(images, text_ids, text_valid)
        p = prefix.shape[1]
        layout = _packing.PackedLayout(p, c.branch_len, 1)
        pos = self._positions(layout, pv)
        cache: list[tuple[Tensor, Tensor]] = []
        pmask = (
            pv[:, None, None, :] | torch.eye(p, dtype=torch.bool, device=pv.device)
        ).contiguous()

        def prefix_attn(_layer: int, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
            cache.append((k, v))
            return F.scaled_dot_product_attention(q, k, v, attn_mask=pmask)

        x = prefix + pos[:, :p]
        for i, blk in enumerate(self.blocks):
            x = blk(x, i, prefix_attn)
        smask = torch.cat(
            [pv, torch.ones(b, c.branch_len, dtype=torch.bool, device=pv.device)], dim=1
        )
        smask = smask[:, None, None, :]

        def suffix_attn(layer: int, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
            kp, vp = cache[layer]
            return F.scaled_dot_product_attention(
                q, torch.cat([kp, k], dim=2), torch.cat([vp, v], dim=2), attn_mask=smask
            )

        def velocity_fn(x_t: Tensor, t: Tensor) -> Tensor:
            s = self.embed_branches(state[:, None], x_t[:, None], t[:, None], context)[:, 0]
            s = s + pos[:, p:]
            for i, blk in enumerate(self.blocks):
                s = blk(s, i, suffix_attn)
            return self.action_out(self.ln_out(s))[:, 1:]

        return velocity_fn


ENCODER_PREFIXES = ("stem.", "keypoints.")
"""State-dict keys of the image encoder a pre-training can supply (`load_encoder`)."""


def load_encoder(model: nn.Module, path: str | Path) -> None:
    """Copy pre-trained image-encoder weights (a safetensors file with exactly the model's
    `ENCODER_PREFIXES` tensors, e.g. from `vlash.sim.manip.encoder_pretrain`) into `model`."""
    from safetensors.torch import load_file

    weights = load_file(str(path))
    own = {k: v for k, v in model.state_dict().items() if k.startswith(ENCODER_PREFIXES)}
    if set(weights) != set(own):
        raise ValueError(
            f"encoder file {path} has keys {sorted(weights)}; the model's encoder has "
            f"{sorted(own)} (a different image_encoder, stem_channels or keypoints?)"
        )
    for k, v in weights.items():
        if v.shape != own[k].shape:
            raise ValueError(
                f"encoder file {path}: {k} is {tuple(v.shape)}, the model's {tuple(own[k].shape)}"
            )
    model.load_state_dict(weights, strict=False)


# ---- raw data <-> model tensors -------------------------------------------------------------


def images_to_tensor(
    batch: Mapping[str, Any], size: int, device: torch.device | str = "cpu"
) -> Tensor:
    """Camera images (uint8 [B, H, W, 3] or float [B, 3, H, W] in [0, 1]) -> [B, cams, 3, size, size]."""
    out = [_images.to_float_images(batch[k], size, device) for k in _images.image_keys(batch)]
    if not out:
        raise ValueError(f"no '{_features.IMAGES_PREFIX}*' keys in the batch: {sorted(batch)}")
    return torch.stack(out, dim=1)


def augment(
    inputs: dict[str, Tensor], state_noise: float, image_shift: int, generator: torch.Generator
) -> dict[str, Tensor]:
    """Training augmentations of `prepare_batch`'s output (see `PolicyConfig.state_noise`,
    `image_shift`): Gaussian noise on the normalized state of every branch, and each sample's
    images shifted by up to `image_shift` pixels (replicate padding, random crop). Drawn from
    `generator`, so a resumed run draws the same."""
    out = dict(inputs)
    if state_noise > 0:
        state = out[_features.STATE]
        noise = torch.randn(state.shape, generator=generator, device=state.device)
        out[_features.STATE] = state + state_noise * noise
    if image_shift > 0:
        images = out["images"]  # [B, cams, 3, h, w]
        b, cams, c, h, w = images.shape
        pad = F.pad(images.flatten(0, 1), (image_shift,) * 4, mode="replicate")
        offsets = torch.randint(
            0, 2 * image_shift + 1, (b * cams, 2), generator=generator, device=images.device
        )
        rows = offsets[:, 0, None] + torch.arange(h, device=images.device)  # [B*cams, h]
        cols = offsets[:, 1, None] + torch.arange(w, device=images.device)
        idx = torch.arange(b * cams, device=images.device)[:, None, None]
        crop = pad.permute(0, 2, 3, 1)[idx, rows[:, :, None], cols[:, None, :]]  # [.., h, w, 3]
        out["images"] = crop.permute(0, 3, 1, 2).reshape(b, cams, c, h, w)
    return out


def prepare_batch(
    batch: Mapping[str, Any],
    config: SmallVLAConfig,
    normalizer: Normalizer,
    device: torch.device | str = "cpu",
) -> dict[str, Tensor]:
    """Collated `OffsetDataset` batch -> model inputs. Single-offset batches ([B, S], [B, H, A])
    become one branch; shared-observation batches keep their N branches."""
    state = torch.as_tensor(batch[_features.STATE]).float().to(device)
    action = torch.as_tensor(batch[_features.ACTION]).float().to(device)
    if action.dim() == 3:
        state, action = state[:, None], action[:, None]
    tasks = batch.get(_features.TASK, [""] * state.shape[0])
    ids, valid = ByteTokenizer(config.max_text_len)(
        [tasks] if isinstance(tasks, str) else list(tasks)
    )
    out = {
        "images": images_to_tensor(batch, config.image_size, device),
        "text_ids": ids.to(device),
        "text_valid": valid.to(device),
        _features.STATE: normalizer.normalize(_features.STATE, state),
        _features.ACTION: normalizer.normalize(_features.ACTION, action),
    }
    shapes = {"action_is_pad": action.shape[:3], "branch_valid": action.shape[:2]}
    for key, shape in shapes.items():
        if key in batch:
            out[key] = torch.as_tensor(batch[key]).bool().to(device).reshape(shape)
    key = _rtc_train.PREFIX_LEN
    if key in batch:  # training-time RTC
        out[key] = torch.as_tensor(batch[key]).long().to(device).reshape(action.shape[:2])
    return out


class SmallVLAPolicy:
    """`ChunkPolicy` around a trained SmallVLA: raw observation in, unnormalized chunk out."""

    def __init__(
        self,
        model: SmallVLA,
        normalizer: Normalizer,
        action_space: ActionSpace,
        *,
        num_steps: int | None = None,
        device: torch.device | str = "cpu",
        seed: int | None = None,
    ):
        if action_space.action_dim != model.config.action_dim:
            raise ValueError(
                f"action space has {action_space.action_dim} dims, model {model.config.action_dim}"
            )
        self.model = model.to(device).eval()
        self.normalizer = normalizer
        self._action_space = action_space
        self.num_steps = num_steps
        self.device = device
        self._gen = torch.Generator(device=device).manual_seed(seed) if seed is not None else None

    @property
    def horizon(self) -> int:
        return self.model.config.horizon

    @property
    def generator(self) -> torch.Generator:
        """The noise generator (made on first use when the policy was built without a
        seed); `manual_seed` it for reproducible chunks, as the benchmarks do."""
        if self._gen is None:
            self._gen = torch.Generator(device=self.device)
        return self._gen

    @property
    def action_space(self) -> ActionSpace:
        return self._action_space

    @property
    def supports_rtc(self) -> bool:
        return True

    @property
    def supports_prefix(self) -> bool:
        """Trained with training-time RTC (config.max_prefix > 0): takes RTCGuidance(use="prefix")."""
        return self.model.config.max_prefix > 0

    def infer(self, observation: Observation, rtc: RTCGuidance | None = None) -> np.ndarray:
        """Chunks [B, H, A]; with `rtc`, RTC guided sampling (real VJP) toward the frozen
        prefix, or (use="prefix") sampling conditioned on the pending actions, clean."""
        return self.infer_staged(observation, rtc)[0]

    def infer_staged(
        self, observation: Observation, rtc: RTCGuidance | None = None
    ) -> tuple[np.ndarray, Mapping[str, float]]:
        """`infer`, and its stages' seconds (`StagedChunkPolicy`): preprocess (tokenize,
        images, normalize, noise), inference (flow sampling), postprocess (unnormalize, copy
        out)."""
        t0 = time.perf_counter()
        c = self.model.config
        state = torch.as_tensor(
            np.asarray(observation[_features.STATE]), dtype=torch.float32, device=self.device
        )
        tasks = observation.get(_features.TASK, "")
        tasks = [tasks] * state.shape[0] if isinstance(tasks, str) else list(tasks)
        ids, valid = self.model.tokenizer(tasks)
        images = images_to_tensor(observation, c.image_size, self.device)
        noise = torch.randn(
            state.shape[0], c.horizon, c.action_dim, generator=self._gen, device=self.device
        )
        inputs = (
            images,
            ids.to(self.device),
            valid.to(self.device),
            self.normalizer.normalize(_features.STATE, state),
        )
        t1 = time.perf_counter()
        if rtc is None:
            with torch.inference_mode():
                a = self.model.sample(*inputs, noise, self.num_steps)
        elif rtc.use == "prefix":  # training-time RTC: the pending actions, clean, at t = 1
            if not self.supports_prefix:
                raise ValueError(
                    "this small VLA was not trained with training-time RTC (max_prefix = 0): "
                    "it cannot condition on an action prefix"
                )
            d = _rtc_train.prefix_length(rtc.delay, rtc.num_valid, c.max_prefix)
            prev = torch.as_tensor(
                np.asarray(rtc.prev_actions), dtype=torch.float32, device=self.device
            )
            clean = self.normalizer.normalize(_features.ACTION, prev)
            mask = _rtc_train.prefix_mask(d, c.horizon).to(self.device)
            with torch.inference_mode():
                velocity = self.model.velocity_fn(*inputs)
                a = _flow.euler_sample_prefix(
                    velocity, noise, self.num_steps or c.num_steps, clean, mask
                )
        else:
            from vlash.core import rtc as _rtc

            w = _rtc.prefix_weights(c.horizon, rtc.delay, rtc.execution_horizon, rtc.num_valid)
            prev = torch.as_tensor(
                np.asarray(rtc.prev_actions), dtype=torch.float32, device=self.device
            )
            target = self.normalizer.normalize(_features.ACTION, prev)
            weights = torch.as_tensor(w, dtype=torch.float32, device=self.device)
            velocity = self.model.velocity_fn(*inputs)
            a = _rtc.guided_sample(velocity, noise, target, weights, self.num_steps or c.num_steps)
        t2 = time.perf_counter()
        a = self.normalizer.unnormalize(_features.ACTION, a)
        out = a.cpu().numpy().astype(np.float64)
        t3 = time.perf_counter()
        return out, {"preprocess": t1 - t0, "inference": t2 - t1, "postprocess": t3 - t2}
