import numpy as np
import pytest
import torch

from vlash.core import features
from vlash.core.action_space import ActionSpace
from vlash.data import offsets
from vlash.policies import small_vla as sv
from vlash.runtime import interfaces as base

CFG = sv.SmallVLAConfig(
    state_dim=3,
    action_dim=2,
    horizon=4,
    image_size=16,
    patch_size=8,
    width=32,
    depth=2,
    heads=2,
    max_text_len=6,
)


def _batch(b=2, n=4, cfg=CFG, seed=0):
    g = torch.Generator().manual_seed(seed)
    model = sv.SmallVLA(cfg)
    ids, valid = model.tokenizer(["pick", "a longer task"][:b])
    batch = {
        "images": torch.rand(b, cfg.num_cameras, 3, cfg.image_size, cfg.image_size, generator=g),
        "text_ids": ids,
        "text_valid": valid,
        features.STATE: torch.randn(b, n, cfg.state_dim, generator=g),
        features.ACTION: torch.randn(b, n, cfg.horizon, cfg.action_dim, generator=g),
    }
    return batch


def _normalizer(state_mean, state_std, action_mean, action_std):
    return sv.Normalizer.from_stats(
        {
            features.STATE: {"mean": state_mean, "std": state_std},
            features.ACTION: {"mean": action_mean, "std": action_std},
        }
    )


def _model(attention="packed", seed=0):
    torch.manual_seed(seed)
    from dataclasses import replace

    return sv.SmallVLA(replace(CFG, attention=attention)).double()


def _double(batch):
    return {k: v.double() if v.is_floating_point() else v for k, v in batch.items()}


@pytest.mark.parametrize("attention", ["packed", "mask"])
def test_packed_loss_equals_mean_of_per_offset_losses(attention):
    model = _model(attention).float()
    batch = _batch()
    b, n = batch[features.ACTION].shape[:2]
    noise = torch.randn(batch[features.ACTION].shape)
    time = torch.rand(b, n)
    packed = model.loss(batch, noise, time)
    singles = []
    for i in range(n):
        one = dict(
            batch,
            **{
                features.STATE: batch[features.STATE][:, i : i + 1],
                features.ACTION: batch[features.ACTION][:, i : i + 1],
            },
        )
        out = model.loss(one, noise[:, i : i + 1], time[:, i : i + 1])
        torch.testing.assert_close(
            out.per_branch[:, 0], packed.per_branch[:, i], rtol=1e-5, atol=1e-6
        )
        singles.append(out.loss)
    torch.testing.assert_close(packed.loss, torch.stack(singles).mean(), rtol=1e-5, atol=1e-6)


def test_mask_and_packed_attention_agree():
    a, m = _model("packed"), _model("mask")
    m.load_state_dict(a.state_dict())
    batch = _double(_batch())
    noise = torch.randn(batch[features.ACTION].shape, dtype=torch.float64)
    time = torch.rand(2, 4, dtype=torch.float64)
    torch.testing.assert_close(
        a.loss(batch, noise, time).per_branch, m.loss(batch, noise, time).per_branch
    )


@pytest.mark.parametrize("attention", ["packed", "mask"])
def test_no_cross_branch_gradient_leakage(attention):
    model = _model(attention)
    batch = _double(_batch())
    state = batch[features.STATE].requires_grad_(True)
    noise = torch.randn(batch[features.ACTION].shape, dtype=torch.float64, requires_grad=True)
    time = torch.rand(2, 4, dtype=torch.float64)
    out = model.loss(batch, noise, time)
    n = state.shape[1]
    for i in range(n):
        gs, gn = torch.autograd.grad(out.per_branch[:, i].sum(), (state, noise), retain_graph=True)
        for j in range(n):
            if j == i:
                assert gs[:, j].abs().sum() > 0 and gn[:, j].abs().sum() > 0
            else:
                assert torch.count_nonzero(gs[:, j]) == 0 and torch.count_nonzero(gn[:, j]) == 0


def test_prefix_padding_does_not_change_result():
    """Padded text tokens are invisible: a longer pad tail gives the same loss."""
    from dataclasses import replace

    torch.manual_seed(0)
    short = sv.SmallVLA(CFG).double()
    long = sv.SmallVLA(replace(CFG, max_text_len=12)).double()
    long.load_state_dict(short.state_dict())
    b1, b2 = _double(_batch()), _double(_batch(cfg=replace(CFG, max_text_len=12)))
    b2[features.STATE], b2[features.ACTION], b2["images"] = (
        b1[features.STATE],
        b1[features.ACTION],
        b1["images"],
    )
    b1["text_ids"], b1["text_valid"] = short.tokenizer(["pick", "ab"])
    b2["text_ids"], b2["text_valid"] = long.tokenizer(["pick", "ab"])
    noise = torch.randn(b1[features.ACTION].shape, dtype=torch.float64)
    time = torch.rand(2, 4, dtype=torch.float64)
    torch.testing.assert_close(short.loss(b1, noise, time).loss, long.loss(b2, noise, time).loss)


def test_cached_sampling_matches_full_forward_euler():
    model = _model().float()
    batch = _batch(n=1)
    noise = torch.randn(2, CFG.horizon, CFG.action_dim)
    state = batch[features.STATE][:, 0]
    fast = model.sample(
        batch["images"], batch["text_ids"], batch["text_valid"], state, noise, num_steps=3
    )
    prefix, pv = model.embed_prefix(batch["images"], batch["text_ids"], batch["text_valid"])

    def v(x, t):
        return model.velocity(
            prefix, pv, model.embed_branches(state[:, None], x[:, None], t[:, None])
        )[:, 0]

    from vlash.core import flow

    with torch.no_grad():
        slow = flow.euler_sample(v, noise, 3)
    torch.testing.assert_close(fast, slow, rtol=1e-4, atol=1e-5)


def _trajs(n_eps=4, T=12):
    rng = np.random.default_rng(0)
    out = []
    for e in range(n_eps):
        state = np.cumsum(rng.normal(size=(T, 3)), axis=0).astype(np.float32)
        action = (state[:, :2] + 1).astype(np.float32)
        img = rng.random((T, 3, 20, 20)).astype(np.float32)
        out.append(offsets.Trajectory(state, action, f"task {e}", {"observation.images.top": img}))
    return out


def test_trains_on_offset_dataset_and_loss_decreases():
    torch.manual_seed(0)
    src = offsets.TrajectorySource(_trajs())
    ds = offsets.OffsetDataset(
        src, offsets.OffsetConfig(max_offset=2, horizon=CFG.horizon, shared_observation=True)
    )
    model = sv.SmallVLA(CFG)
    norm = sv.Normalizer.from_stats(ds.stats())
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False)
    batch = sv.prepare_batch(next(iter(loader)), CFG, norm)
    assert batch[features.STATE].shape == (8, 3, 3) and batch["action_is_pad"].shape == (8, 3, 4)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(batch[features.ACTION].shape, generator=g)
    time = torch.rand(batch[features.ACTION].shape[:2], generator=g)
    first = model.loss(batch, noise, time).loss.item()
    for _ in range(30):
        opt.zero_grad()
        model.loss(batch, noise, time).loss.backward()
        opt.step()
    assert model.loss(batch, noise, time).loss.item() < 0.5 * first


def test_policy_implements_chunk_protocol():
    model = sv.SmallVLA(CFG)
    norm = _normalizer([0.0] * 3, [1.0] * 3, [5.0] * 2, [0.01] * 2)
    policy = sv.SmallVLAPolicy(
        model, norm, ActionSpace.absolute(2, state_dim=3), num_steps=2, seed=0
    )
    assert isinstance(policy, base.ChunkPolicy)
    obs = {
        features.STATE: np.zeros((3, 3)),
        "observation.images.top": np.zeros((3, 24, 24, 3), np.uint8),
        features.TASK: ["a", "b", "c"],
    }
    chunk = policy.infer(obs)
    assert chunk.shape == (3, CFG.horizon, 2) and np.isfinite(chunk).all()
    assert abs(chunk.mean() - 5.0) < 0.5  # unnormalized with the action statistics
    assert policy.horizon == CFG.horizon and policy.supports_rtc
    with pytest.raises(ValueError, match="action space"):
        sv.SmallVLAPolicy(model, norm, ActionSpace.absolute(3))


def test_save_and_load_pretrained_roundtrip(tmp_path):
    model = sv.SmallVLA(CFG)
    norm = _normalizer([0.0, 1.0, 2.0], [1.0] * 3, [0.0] * 2, [2.0] * 2)
    from vlash.policies import pretrained

    meta = pretrained.PolicyMeta("small_vla", CFG.horizon, ActionSpace.absolute(2, state_dim=3))
    pretrained.save(sv.SmallVLAPolicy(model, norm, meta.action_space), tmp_path / "m", meta)
    loaded, meta2 = pretrained.load(tmp_path / "m")
    m2, n2 = loaded.model, loaded.normalizer
    assert meta2 == meta
    assert m2.config == CFG
    for (k, a), (_, b) in zip(model.state_dict().items(), m2.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert np.array_equal(
        n2.features[features.STATE].mean, norm.features[features.STATE].mean
    ) and np.array_equal(n2.features[features.ACTION].std, norm.features[features.ACTION].std)
    assert n2.eps == norm.eps == 1e-6


def test_rtc_guidance_pulls_the_frozen_prefix_toward_the_previous_chunk():
    torch.manual_seed(0)
    model = sv.SmallVLA(CFG)
    norm = sv.Normalizer.identity({features.STATE: 3, features.ACTION: 2})
    policy = sv.SmallVLAPolicy(
        model, norm, ActionSpace.absolute(2, state_dim=3), num_steps=5, seed=0
    )
    obs = {
        features.STATE: np.zeros((2, 3)),
        "observation.images.top": np.zeros((2, 16, 16, 3), np.uint8),
        features.TASK: "t",
    }
    free = policy.infer(obs)
    prev = np.full((2, CFG.horizon, 2), 3.0)
    policy = sv.SmallVLAPolicy(
        model, norm, ActionSpace.absolute(2, state_dim=3), num_steps=5, seed=0
    )
    guided = policy.infer(
        obs, base.RTCGuidance(prev, num_valid=CFG.horizon, delay=2, execution_horizon=1)
    )
    assert guided.shape == free.shape
    # the frozen prefix (first d=2 actions) moves toward the previous chunk's actions
    assert np.abs(guided[:, :2] - 3.0).mean() < 0.5 * np.abs(free[:, :2] - 3.0).mean()
