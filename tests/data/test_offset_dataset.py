import numpy as np
import pytest
import torch

from vlash.core import features
from vlash.data import offsets


def _trajs():
    """Two episodes (lengths 6 and 4); state = 10*ep + t, action = 10*ep + t + 0.5."""
    out = []
    for ep, n in enumerate((6, 4)):
        t = np.arange(n, dtype=np.float32)
        state = np.stack([10 * ep + t, -(10 * ep + t)], axis=1)
        action = state + 0.5
        img = np.broadcast_to((10 * ep + t)[:, None, None, None], (n, 1, 2, 2)).copy()
        out.append(
            offsets.Trajectory(
                state, action, task=f"ep{ep}", images={"observation.images.cam": img}
            )
        )
    return out


def _ds(**kw):
    return offsets.OffsetDataset(offsets.TrajectorySource(_trajs()), offsets.OffsetConfig(**kw))


def test_offset_indices_by_hand():
    # frame t=3 of an episode ending (exclusive) at 6, H=3, offsets 0..3
    idx = offsets.offset_indices(np.array([3]), np.array([[0, 1, 2, 3]]), np.array([6]), 3)
    assert idx.state_row.tolist() == [[3, 4, 5, 5]]
    assert idx.action_rows.tolist() == [[[3, 4, 5], [4, 5, 5], [5, 5, 5], [5, 5, 5]]]
    assert idx.action_is_pad.tolist() == [
        [[False, False, False], [False, False, True], [False, True, True], [True, True, True]]
    ]
    assert idx.branch_valid.tolist() == [[True, True, True, False]]
    a = offsets.offset_indices(np.array([3]), np.array([[0, 1, 2]]), np.array([6]), 3, "action")
    assert a.state_row.tolist() == [[3, 3, 4]] and a.state_from_action.tolist() == [
        [False, True, True]
    ]


def test_shared_observation_sample_on_hand_built_trajectory():
    ds = _ds(max_offset=2, horizon=3, shared_observation=True)
    s = ds[7]  # episode 1, t = 1 (episode rows 6..9)
    assert s[features.TASK] == "ep1"
    assert s["observation.images.cam"].flatten()[0].item() == 11  # image at t, not t+d
    assert s[features.STATE][:, 0].tolist() == [11, 12, 13]
    assert s[features.ACTION][:, :, 0].tolist() == [
        [11.5, 12.5, 13.5],
        [12.5, 13.5, 13.5],
        [13.5, 13.5, 13.5],
    ]
    assert s[offsets.IS_PAD].tolist() == [[False] * 3, [False, False, True], [False, True, True]]
    assert s[offsets.OFFSET].tolist() == [0, 1, 2]
    assert s[offsets.BRANCH_VALID].all()


def test_state_from_action_mode():
    ds = _ds(max_offset=2, horizon=2, shared_observation=True, state_from="action")
    s = ds[2]
    # d=0: the state column; d>=1: the commanded action at t+d-1
    assert s[features.STATE][:, 0].tolist() == [2.0, 2.5, 3.5]


def test_state_from_action_keeps_undriven_dims_at_the_observation():
    # dim 1 driven by no action (a gripper's measured closure): s_t, as the engine keeps it
    for shared in (True, False):
        ds = _ds(
            max_offset=2, horizon=2, shared_observation=shared, state_from="action",
            state_source=(0, None),
        )  # fmt: skip
        idx = np.arange(len(ds))
        batch = ds.batch(idx)
        state, delta = batch[features.STATE], batch[offsets.OFFSET]
        src = offsets.TrajectorySource(_trajs())
        t_state = src.state[torch.as_tensor(idx)]
        if shared:
            assert state[2, :, 0].tolist() == [2.0, 2.5, 3.5]  # driven: as before
            assert state[2, :, 1].tolist() == [-2.0, -2.0, -2.0]  # undriven: s_t in every branch
            assert torch.equal(state[..., 1], t_state[:, None, 1].expand_as(state[..., 1]))
        else:
            d0 = delta == 0
            # d = 0 reads the state column; d >= 1 keeps the undriven dim at s_t
            assert torch.equal(state[..., 1], t_state[:, 1])
            assert torch.equal(state[d0], t_state[d0])
            late = ~d0 & batch[offsets.BRANCH_VALID]  # a_t+d-1 inside the episode
            assert late.any()
            assert (state[late, 0] == t_state[late, 0] + delta[late] - 0.5).all()
        # the per-item path agrees with the batched one
        assert torch.equal(ds[5][features.STATE], state[5])


def test_single_offset_mode_is_deterministic_and_covers_range():
    ds = _ds(max_offset=3, horizon=2)
    draws = [ds[i][offsets.OFFSET].item() for i in range(len(ds))]
    assert draws == [ds[i][offsets.OFFSET].item() for i in range(len(ds))]
    seen = set()
    for epoch in range(20):
        ds.set_epoch(epoch)
        seen |= {ds.draw_offset(i) for i in range(len(ds))}
    assert seen == {0, 1, 2, 3}
    s = ds[0]
    d = s[offsets.OFFSET].item()
    assert s[features.STATE][0].item() == d  # episode 0: state == t + d
    assert s["observation.images.cam"].flatten()[0].item() == 0


def test_single_offset_matches_shared_branch():
    single, shared = (
        _ds(max_offset=3, horizon=4),
        _ds(max_offset=3, horizon=4, shared_observation=True),
    )
    for i in range(len(single)):
        a, b = single[i], shared[i]
        d = a[offsets.OFFSET].item()
        for key in (features.STATE, features.ACTION, offsets.IS_PAD):
            assert torch.equal(a[key], b[key][d])


def test_delta_zero_is_plain_finetuning():
    ds = _ds(max_offset=0, horizon=3)
    src = offsets.TrajectorySource(_trajs())
    for i in range(len(ds)):
        s = ds[i]
        assert s[offsets.OFFSET].item() == 0
        assert torch.equal(s[features.STATE], src.state[i])
        end = 6 if i < 6 else 10
        rows = [min(i + k, end - 1) for k in range(3)]
        assert torch.equal(s[features.ACTION], src.action[rows])
        assert s[offsets.IS_PAD].tolist() == [i + k >= end for k in range(3)]


def test_collates_into_batches():
    ds = _ds(max_offset=1, horizon=2, shared_observation=True)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch[features.ACTION].shape == (4, 2, 2, 2)
    assert batch[features.STATE].shape == (4, 2, 2)
    assert batch[features.TASK] == ["ep0"] * 4


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="shortest episode"):
        _ds(max_offset=4, horizon=2)
    tr = _trajs()
    bad = [offsets.Trajectory(t.state[:, :1], t.action, t.task) for t in tr]
    with pytest.raises(ValueError, match="same space"):
        offsets.OffsetDataset(
            offsets.TrajectorySource(bad), offsets.OffsetConfig(1, 2, state_from="action")
        )
    with pytest.raises(ValueError, match="state_source has 1 entries"):
        _ds(max_offset=1, horizon=2, state_from="action", state_source=(0,))
    with pytest.raises(ValueError, match="outside the action dims"):
        _ds(max_offset=1, horizon=2, state_from="action", state_source=(0, 2))
    with pytest.raises(ValueError, match="state_from"):
        offsets.OffsetConfig(state_from="future")
    with pytest.raises(ValueError):
        offsets.OffsetConfig(max_offset=-1)
