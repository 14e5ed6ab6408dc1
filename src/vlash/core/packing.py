"""Shared-observation packing: one observation prefix, N offset branches, one sequence.

Layout of a packed sequence (P prefix tokens, N branches of S tokens each)::

    [ o_t (P) | s_t, A_t (S) | s_t+1, A_t+1 (S) | ... | s_t+N-1, A_t+N-1 (S) ]

Attention (True = may attend):

    query \\ key   prefix   branch 0   branch 1   ...
    prefix         yes      no         no
    branch 0       yes      intra      no
    branch 1       yes      no         intra

Every branch's position ids start at the prefix length, so from the model's point of view
each branch is the suffix of its own (o_t, s_t+d, A_t+d) example; o_t is encoded once.

Two equivalent ways to run attention over this layout are provided:
- `block_mask` + `torch.nn.functional.scaled_dot_product_attention` (a boolean mask,
  broadcast over heads; what LeRobot's models accept), and
- `packed_attention`, which never computes the masked-out blocks: prefix queries attend the
  prefix; branch queries score the shared prefix keys and their own branch's keys only.
`segment_mask` states the same rule for any token order (SmolVLA keeps states and actions
in different streams).
Torch only; no LeRobot.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor


@dataclass(frozen=True)
class PackedLayout:
    """Sizes of a packed sequence. num_branches = Delta_max + 1 in shared-observation mode;
    num_branches = 1 is a plain prefix/suffix (prefix-LM) sequence."""

    prefix_len: int
    branch_len: int
    num_branches: int

    def __post_init__(self) -> None:
        if self.prefix_len < 0 or self.branch_len < 1 or self.num_branches < 1:
            raise ValueError(f"invalid packed layout {self}")

    @property
    def total_len(self) -> int:
        return self.prefix_len + self.branch_len * self.num_branches

    def branch_slice(self, i: int) -> slice:
        """Token range of branch i in the packed sequence."""
        if not 0 <= i < self.num_branches:
            raise IndexError(f"branch {i} outside [0, {self.num_branches})")
        start = self.prefix_len + i * self.branch_len
        return slice(start, start + self.branch_len)

    def segment_ids(self, device: torch.device | str | None = None) -> Tensor:
        """[L] long: -1 for prefix tokens, i for tokens of branch i."""
        prefix = torch.full((self.prefix_len,), -1, dtype=torch.long, device=device)
        branches = torch.arange(self.num_branches, device=device).repeat_interleave(self.branch_len)
        return torch.cat([prefix, branches])


def block_mask(
    layout: PackedLayout,
    *,
    prefix_valid: Tensor | None = None,
    branch_valid: Tensor | None = None,
    intra_branch: Tensor | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Boolean attention mask (True = attend) for a packed sequence.

    prefix_valid: optional [B, P] bool, False for padding prefix tokens (never attended).
    branch_valid: optional [B, N, S] bool, False for padding suffix tokens (never attended).
    intra_branch: optional [S, S] bool, the pattern inside one branch (query, key); default
        all True. pi0 uses a block-causal pattern here (the state token does not see actions).
    Returns [L, L] without padding masks, else [B, L, L]; add a head dim with `[:, None]`.
    Every query keeps its own diagonal so that no row is empty (SDPA returns NaN for those).
    """
    seg = layout.segment_ids(device)
    q, k = seg[:, None], seg[None, :]
    mask = (k == -1) | ((q == k) & (q >= 0))
    if intra_branch is not None:
        s = layout.branch_len
        if intra_branch.shape != (s, s):
            raise ValueError(f"intra_branch must be [{s}, {s}], got {tuple(intra_branch.shape)}")
        local = torch.arange(layout.total_len, device=device) - layout.prefix_len
        local = local.remainder(s)
        inner = intra_branch.to(device)[local[:, None], local[None, :]]
        mask = mask & (inner | (k == -1))
    key_valid = _key_valid(layout, prefix_valid, branch_valid)
    if key_valid is not None:
        mask = mask[None] & key_valid[:, None, :]
    eye = torch.eye(layout.total_len, dtype=torch.bool, device=device)
    return mask | eye


def segment_mask(segments: Tensor, levels: Tensor, key_valid: Tensor | None = None) -> Tensor:
    """The same rule for any token order: query q may attend key k when k is valid, k is in
    the shared observation (segment -1) or in q's own branch, and level[k] <= level[q]
    (big_vision's cumulative "mask_ar" levels: 0 for the prefix, increasing inside a branch).
    Used when a model keeps branch tokens in separate streams (SmolVLA: states in the VLM
    stream, actions in the expert). segments, levels: [L]; key_valid: [B, L]. -> [(B,) L, L]."""
    q_seg, k_seg = segments[:, None], segments[None, :]
    mask = ((k_seg == -1) | (k_seg == q_seg)) & (levels[None, :] <= levels[:, None])
    if key_valid is not None:
        mask = mask[None] & key_valid.bool()[:, None, :]
    return mask | torch.eye(len(segments), dtype=torch.bool, device=segments.device)


def _key_valid(
    layout: PackedLayout, prefix_valid: Tensor | None, branch_valid: Tensor | None
) -> Tensor | None:
    if prefix_valid is None and branch_valid is None:
        return None
    ref = prefix_valid if prefix_valid is not None else branch_valid
    assert ref is not None
    b, dev = ref.shape[0], ref.device
    if prefix_valid is None:
        prefix_valid = torch.ones(b, layout.prefix_len, dtype=torch.bool, device=dev)
    if branch_valid is None:
        branch_valid = torch.ones(
            b, layout.num_branches, layout.branch_len, dtype=torch.bool, device=dev
        )
    _check_shapes(layout, prefix_valid, branch_valid)
    return torch.cat([prefix_valid.bool(), branch_valid.bool().flatten(1)], dim=1)


def _check_shapes(layout: PackedLayout, prefix_valid: Tensor, branch_valid: Tensor) -> None:
    if prefix_valid.shape[1:] != (layout.prefix_len,):
        raise ValueError(f"prefix_valid must be [B, {layout.prefix_len}]")
    if branch_valid.shape[1:] != (layout.num_branches, layout.branch_len):
        raise ValueError(f"branch_valid must be [B, {layout.num_branches}, {layout.branch_len}]")


def position_ids(
    layout: PackedLayout,
    *,
    prefix_valid: Tensor | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Position ids: prefix tokens 0..P-1, every branch P..P+S-1 (the same for all branches).

    With prefix_valid [B, P], padding tokens do not advance the position (as in pi0:
    cumsum of the valid mask - 1) and branches start at the number of valid prefix tokens;
    the result is then [B, L], else [L].
    """
    branch = torch.arange(layout.branch_len, device=device).repeat(layout.num_branches)
    if prefix_valid is None:
        prefix = torch.arange(layout.prefix_len, device=device)
        return torch.cat([prefix, branch + layout.prefix_len])
    pv = prefix_valid.long()
    prefix = (pv.cumsum(dim=1) - 1).clamp_min(0)
    start = pv.sum(dim=1, keepdim=True)
    return torch.cat([prefix, start + branch.to(pv.device)[None]], dim=1)


def pack(prefix: Tensor, branches: Tensor) -> Tensor:
    """[B, P, D] prefix and [B, N, S, D] branches -> [B, P + N*S, D]."""
    b, n, s, d = branches.shape
    if prefix.shape[0] != b or prefix.shape[-1] != d:
        raise ValueError(
            f"prefix {tuple(prefix.shape)} does not match branches {tuple(branches.shape)}"
        )
    return torch.cat([prefix, branches.reshape(b, n * s, d)], dim=1)


def unpack(x: Tensor, layout: PackedLayout) -> tuple[Tensor, Tensor]:
    """[B, L, ...] packed -> ([B, P, ...] prefix, [B, N, S, ...] branches)."""
    if x.shape[1] != layout.total_len:
        raise ValueError(f"sequence length {x.shape[1]} != layout length {layout.total_len}")
    p = layout.prefix_len
    branches = x[:, p:].reshape(x.shape[0], layout.num_branches, layout.branch_len, *x.shape[2:])
    return x[:, :p], branches


def packed_attention(
    q: Tensor,
    k: Tensor,
    v: Tensor,
    layout: PackedLayout,
    *,
    prefix_valid: Tensor | None = None,
    intra_branch: Tensor | None = None,
) -> Tensor:
    """Attention over a packed sequence without computing the masked-out blocks.

    q, k, v: [B, H, L, Dh]. Equivalent to SDPA with `block_mask(layout, ...)` (up to float
    rounding) but costs P^2 + N*S*(P+S) instead of (P+N*S)^2 score entries: prefix queries
    attend the prefix only (SDPA); each branch query scores the prefix keys (one matmul for
    all branches, the prefix K/V are never copied per branch) and its own branch's keys, with
    one softmax over both. prefix_valid: optional [B, P] bool key-padding mask of the prefix.
    """
    b, h, L, dh = q.shape
    p, n, s = layout.prefix_len, layout.num_branches, layout.branch_len
    if layout.total_len != L:
        raise ValueError(f"sequence length {L} != layout length {layout.total_len}")
    if prefix_valid is not None and bool(prefix_valid.all()):
        prefix_valid = None  # nothing to mask: use the unmasked kernels
    out_prefix = None
    if p > 0:
        pmask = None
        if prefix_valid is not None:
            eye = torch.eye(p, dtype=torch.bool, device=q.device)
            pmask = prefix_valid.bool()[:, None, None, :] | eye  # [B, 1, P, P]
        out_prefix = F.scaled_dot_product_attention(
            q[:, :, :p], k[:, :, :p], v[:, :, :p], attn_mask=pmask
        )
    scale = dh**-0.5
    qb = q[:, :, p:]  # [B, H, N*S, Dh]
    kb = k[:, :, p:].reshape(b, h, n, s, dh)
    vb = v[:, :, p:].reshape(b, h, n, s, dh)
    own = (qb.reshape(b, h, n, s, dh) @ kb.transpose(-1, -2)) * scale  # [B, H, N, S, S]
    eye_s = torch.eye(s, dtype=torch.bool, device=q.device)
    if intra_branch is not None:
        own = own.masked_fill(~(intra_branch.bool().to(q.device) | eye_s), float("-inf"))
    softmax_dtype = torch.promote_types(q.dtype, torch.float32)
    if p == 0:
        probs = torch.softmax(own, dim=-1, dtype=softmax_dtype).to(q.dtype)
        return (probs @ vb).reshape(b, h, n * s, dh)
    pre = (qb @ k[:, :, :p].transpose(-1, -2) * scale).reshape(b, h, n, s, p)
    if prefix_valid is not None:
        pre = pre.masked_fill(~prefix_valid.bool()[:, None, None, None, :], float("-inf"))
    probs = torch.softmax(torch.cat([pre, own], dim=-1), dim=-1, dtype=softmax_dtype).to(q.dtype)
    out_b = probs[..., :p].reshape(b, h, n * s, p) @ v[:, :, :p]
    out_b = out_b + (probs[..., p:] @ vb).reshape(b, h, n * s, dh)
    assert out_prefix is not None  # p > 0 here
    return torch.cat([out_prefix, out_b], dim=2)
