import pytest
import torch
import torch.nn.functional as F

from vlash.core import packing


def _reference_mask(p: int, s: int, n: int) -> torch.Tensor:
    """Independent construction, cell by cell."""
    L = p + n * s
    m = torch.zeros(L, L, dtype=torch.bool)
    for i in range(L):
        for j in range(L):
            bi = -1 if i < p else (i - p) // s
            bj = -1 if j < p else (j - p) // s
            m[i, j] = bj == -1 or (bi == bj and bi >= 0)
    return m


@pytest.mark.parametrize(("p", "s", "n"), [(5, 3, 4), (0, 2, 3), (4, 1, 1), (7, 4, 2)])
def test_block_mask_matches_reference(p, s, n):
    layout = packing.PackedLayout(p, s, n)
    assert torch.equal(packing.block_mask(layout), _reference_mask(p, s, n))


def test_block_mask_is_bool_and_has_no_empty_rows():
    layout = packing.PackedLayout(3, 2, 2)
    pv = torch.tensor([[True, True, False], [False, False, False]])
    m = packing.block_mask(layout, prefix_valid=pv)
    assert m.dtype == torch.bool and m.shape == (2, 7, 7)
    assert m.any(dim=-1).all()
    assert not m[0, :, 2][torch.arange(7) != 2].any()  # padding key attended by no other query


def test_intra_branch_pattern_applies_only_inside_branches():
    layout = packing.PackedLayout(2, 3, 2)
    causal = torch.tensor([[1, 0, 0], [1, 1, 0], [1, 1, 1]], dtype=torch.bool)
    m = packing.block_mask(layout, intra_branch=causal)
    for b in range(2):
        sl = layout.branch_slice(b)
        assert torch.equal(m[sl, sl], causal)
        assert m[sl, :2].all()
    assert not m[layout.branch_slice(0), layout.branch_slice(1)].any()


def test_position_ids_restart_each_branch_at_prefix_length():
    layout = packing.PackedLayout(4, 3, 3)
    pos = packing.position_ids(layout)
    assert pos.tolist() == [0, 1, 2, 3] + [4, 5, 6] * 3
    pv = torch.tensor([[True, True, True, False]])
    pos = packing.position_ids(layout, prefix_valid=pv)
    assert pos[0, 4:].tolist() == [3, 4, 5] * 3
    assert pos[0, :3].tolist() == [0, 1, 2]


def test_pack_unpack_roundtrip():
    layout = packing.PackedLayout(5, 2, 3)
    prefix, branches = torch.randn(2, 5, 4), torch.randn(2, 3, 2, 4)
    x = packing.pack(prefix, branches)
    assert x.shape == (2, layout.total_len, 4)
    p2, b2 = packing.unpack(x, layout)
    assert torch.equal(p2, prefix) and torch.equal(b2, branches)
    assert torch.equal(x[:, layout.branch_slice(1)], branches[:, 1])


@pytest.mark.parametrize("with_pad", [False, True])
@pytest.mark.parametrize("with_intra", [False, True])
def test_packed_attention_equals_masked_sdpa(with_pad, with_intra):
    torch.manual_seed(0)
    layout = packing.PackedLayout(6, 3, 4)
    b, h, dh = 2, 2, 8
    q, k, v = (torch.randn(b, h, layout.total_len, dh, dtype=torch.float64) for _ in range(3))
    pv = torch.tensor([[True] * 6, [True] * 4 + [False] * 2]) if with_pad else None
    intra = torch.tril(torch.ones(3, 3, dtype=torch.bool)) if with_intra else None
    mask = packing.block_mask(layout, prefix_valid=pv, intra_branch=intra)
    mask = mask[:, None] if mask.dim() == 3 else mask
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    out = packing.packed_attention(q, k, v, layout, prefix_valid=pv, intra_branch=intra)
    torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-10)


def test_packed_branch_equals_unpacked_sequence():
    """A branch inside the packed sequence sees exactly what a lone (prefix, branch) sequence sees."""
    torch.manual_seed(1)
    layout = packing.PackedLayout(5, 2, 3)
    q, k, v = (torch.randn(1, 1, layout.total_len, 4, dtype=torch.float64) for _ in range(3))
    out = packing.packed_attention(q, k, v, layout)
    single = packing.PackedLayout(5, 2, 1)
    for i in range(3):
        idx = torch.cat([torch.arange(5), torch.arange(layout.total_len)[layout.branch_slice(i)]])
        o1 = packing.packed_attention(q[:, :, idx], k[:, :, idx], v[:, :, idx], single)
        torch.testing.assert_close(out[:, :, layout.branch_slice(i)], o1[:, :, 5:])


def test_invalid_layout_and_shapes_raise():
    with pytest.raises(ValueError):
        packing.PackedLayout(3, 0, 1)
    layout = packing.PackedLayout(3, 2, 2)
    with pytest.raises(ValueError, match="intra_branch"):
        packing.block_mask(layout, intra_branch=torch.ones(3, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="prefix_valid"):
        packing.block_mask(layout, prefix_valid=torch.ones(1, 4, dtype=torch.bool))


def test_segment_mask_reproduces_block_mask_with_intra_pattern():
    layout = packing.PackedLayout(3, 3, 2)
    causal = torch.tril(torch.ones(3, 3, dtype=torch.bool))
    levels = torch.cat([torch.zeros(3, dtype=torch.long), torch.arange(1, 4).repeat(2)])
    pv = torch.tensor([[True, False, True]])
    key_valid = torch.cat([pv, torch.ones(1, 6, dtype=torch.bool)], dim=1)
    got = packing.segment_mask(layout.segment_ids(), levels, key_valid)
    assert torch.equal(got, packing.block_mask(layout, prefix_valid=pv, intra_branch=causal))


def test_segment_mask_isolates_branches_in_any_order():
    # [prefix, state_0, state_1 | act_0, act_1]: states and actions in separate streams
    seg = torch.tensor([-1, -1, 0, 1, 0, 1])
    lev = torch.tensor([0, 0, 1, 1, 2, 2])
    m = packing.segment_mask(seg, lev)
    assert m[4].tolist() == [True, True, True, False, True, False]  # act_0: prefix, state_0, itself
    assert m[3].tolist() == [True, True, False, True, False, False]  # state_1: prefix, itself
    assert m[0].tolist() == [True, True, False, False, False, False]  # prefix: prefix only
