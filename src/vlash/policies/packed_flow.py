"""Shared-observation flow-matching loss for any prefix/suffix VLA, written once.

A backbone only says how to embed the observation prefix, how to embed one suffix branch
(state + noisy actions at a flow time), how to run its transformer over an embedded
sequence with a boolean mask and position ids, and how to read velocities out. This module
packs the N branches after the prefix (`vlash.core.packing`), builds the mask and position
ids, and computes the masked loss (`vlash.core.flow`). pi0 and SmolVLA adapters implement
the protocol around LeRobot's modules; N = 1 is ordinary fine-tuning.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import torch
from torch import Tensor

from vlash.core import flow as _flow
from vlash.core import packing as _packing


class PrefixSuffixBackbone(Protocol):
    def embed_prefix(self, observation: Any) -> tuple[Tensor, Tensor]:
        """-> prefix embeddings [B, P, D], valid mask [B, P] (bool)."""
        ...

    def embed_suffix(self, state: Tensor, x_t: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
        """state [M, S], x_t [M, H, A], t [M] (0 = noise, 1 = data) -> embeddings [M, Ls, D] and
        the within-branch attention pattern [Ls, Ls] (bool)."""
        ...

    def transformer(
        self, prefix: Tensor, suffix: Tensor, mask: Tensor, position_ids: Tensor
    ) -> Tensor:
        """prefix [B, P, D], packed suffix [B, N*Ls, D], mask [B, L, L] bool, positions [B, L]
        -> suffix outputs [B, N*Ls, D']."""
        ...

    def velocity(self, suffix_out: Tensor) -> Tensor:
        """One branch's outputs [M, Ls, D'] -> velocity [M, H, A] (0 -> 1 convention)."""
        ...


def packed_velocity(
    backbone: PrefixSuffixBackbone, observation: Any, state: Tensor, x_t: Tensor, t: Tensor
) -> Tensor:
    """state [B, N, S], x_t [B, N, H, A], t [B, N] -> velocities [B, N, H, A]: the prefix is
    embedded and encoded once, and every branch sees it and only itself."""
    b, n = state.shape[:2]
    prefix, prefix_valid = backbone.embed_prefix(observation)
    suffix, intra = backbone.embed_suffix(state.flatten(0, 1), x_t.flatten(0, 1), t.flatten(0, 1))
    ls = suffix.shape[1]
    layout = _packing.PackedLayout(prefix.shape[1], ls, n)
    mask = _packing.block_mask(
        layout, prefix_valid=prefix_valid.bool(), intra_branch=intra, device=prefix.device
    )
    pos = _packing.position_ids(layout, prefix_valid=prefix_valid.bool(), device=prefix.device)
    out = backbone.transformer(prefix, suffix.reshape(b, n * ls, -1).to(prefix.dtype), mask, pos)
    v = backbone.velocity(out.reshape(b * n, ls, out.shape[-1]))
    return v.reshape(b, n, *v.shape[1:])


PackedVelocityFn = Callable[[Any, Tensor, Tensor, Tensor], Tensor]
"""(observation, state [B, N, S], x_t [B, N, H, A], t [B, N]) -> velocity [B, N, H, A]."""


def packed_flow_loss(
    velocity_fn: PackedVelocityFn | PrefixSuffixBackbone,
    observation: Any,
    state: Tensor,
    actions: Tensor,
    *,
    noise: Tensor | None = None,
    time: Tensor | None = None,
    action_is_pad: Tensor | None = None,
    branch_valid: Tensor | None = None,
    dim_mask: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> _flow.FlowLoss:
    """Flow loss of N offset branches sharing one observation; each branch has its own noise
    and time, and the loss is the mean over valid branches. `velocity_fn` is a backbone (packed
    by `packed_velocity`) or a function with its own packing (SmolVLA's two-stream layout).
    Noise, time and the masked loss are `flow.flow_matching_loss`'s; velocities are taken in
    float32 for the loss."""

    def velocity(x_t: Tensor, t: Tensor) -> Tensor:
        if callable(velocity_fn):
            v = velocity_fn(observation, state, x_t, t)
        else:
            v = packed_velocity(velocity_fn, observation, state, x_t, t)
        return v.float()

    return _flow.flow_matching_loss(
        velocity,
        actions,
        noise=noise,
        time=time,
        generator=generator,
        action_is_pad=action_is_pad,
        branch_valid=branch_valid,
        dim_mask=dim_mask,
    )
