from dataclasses import dataclass

import numpy as np
import pytest
import torch

from vlash.core import features
from vlash.core.action_space import ActionSpace
from vlash.policies import flow_mixer as fm
from vlash.runtime.interfaces import ChunkPolicy, RTCGuidance

TINY = fm.FlowMixerConfig(
    state_dim=2, env_dim=1, action_dim=2, width=16, num_blocks=2, token_hidden=8, channel_hidden=32
)


@dataclass(frozen=True)
class Episode:
    """One in-memory demonstration: state [T, S], env_state [T, E], action [T, A]."""

    state: np.ndarray
    env_state: np.ndarray
    action: np.ndarray


def make_policy(episodes, action_space, cfg, seed=0):
    """An untrained policy normalized for `episodes` (training goes through vlash.training)."""
    obs = np.concatenate([np.concatenate([e.state, e.env_state], 1) for e in episodes])
    acts = np.concatenate([e.action for e in episodes])
    torch.manual_seed(seed)
    return fm.FlowMixerPolicy(cfg, action_space, fm.fit_normalizer(obs, acts), seed=seed)


def _episodes(n=40, length=20, seed=0):
    """Delta actions that step the state toward a goal given in the environment state."""
    rng = np.random.default_rng(seed)
    eps = []
    for _ in range(n):
        goal = rng.uniform(-1, 1)
        s = rng.uniform(-1, 1, 2)
        states, actions = [], []
        for _ in range(length):
            a = np.clip(0.3 * (goal - s), -0.1, 0.1)
            states.append(s.copy())
            actions.append(a)
            s = s + a
        eps.append(Episode(np.array(states), np.full((length, 1), goal), np.array(actions)))
    return eps


def _obs(b=4):
    return {
        features.STATE: np.zeros((b, 2)),
        features.ENV_STATE: np.full((b, 1), 0.5),
    }


def test_protocol_and_shapes():
    policy = make_policy(_episodes(4), ActionSpace.delta(2), TINY)
    assert isinstance(policy, ChunkPolicy) and policy.supports_rtc and policy.horizon == 8
    chunk = policy.infer(_obs())
    assert chunk.shape == (4, 8, 2) and chunk.dtype == np.float64 and np.isfinite(chunk).all()


def test_training_learns_the_demonstrated_chunks(tmp_path):
    """Through the one trainer (`vlash.training`), on in-memory episodes with offsets."""
    from vlash.data import offsets
    from vlash.training import trainer
    from vlash.training.config import DatasetConfig, OptimizerConfig, PolicyConfig, TrainConfig

    eps = _episodes()
    trajectories = [
        offsets.Trajectory(e.state, e.action, observation={features.ENV_STATE: e.env_state})
        for e in eps
    ]
    dataset = offsets.OffsetDataset(
        offsets.TrajectorySource(trajectories), offsets.OffsetConfig(max_offset=2, horizon=8)
    )
    cfg = TrainConfig(
        dataset=DatasetConfig(max_offset=2, shared_observation=False, action_kind="delta"),
        policy=PolicyConfig(
            type="flow_mixer", horizon=8, width=16, num_blocks=2, token_hidden=8, channel_hidden=32
        ),
        optimizer=OptimizerConfig(
            lr=1e-2, betas=(0.9, 0.999), weight_decay=1e-4, grad_clip_norm=1.0,
            warmup_steps=5, decay_steps=100, decay_lr=0.0,
        ),
        output_dir=str(tmp_path), steps=100, batch_size=32, save_every=100, cpu=True,
        num_threads=1, progress=False,
    )  # fmt: skip
    res = trainer.train(cfg, dataset)
    losses, policy = res.losses, res.module.policy.eval()
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:20])
    chunk = policy.infer(_obs(64))
    expected = np.clip(0.3 * 0.5, -0.1, 0.1)  # first action from state 0 toward goal 0.5
    assert abs(np.median(chunk[:, 0]) - expected) < 0.05


def test_rtc_guidance_inpaints_the_frozen_prefix():
    torch.manual_seed(0)
    policy = make_policy(_episodes(4), ActionSpace.delta(2), TINY)  # untrained: far off
    prev = np.full((8, 8, 2), 0.7)
    guide = RTCGuidance(prev_actions=prev, num_valid=8, delay=3, execution_horizon=2)
    free = policy.infer(_obs(8))
    guided = policy.infer(_obs(8), guide)
    err_free = np.abs(free[:, :3] - prev[:, :3]).mean()
    err_guided = np.abs(guided[:, :3] - prev[:, :3]).mean()
    assert err_guided < 0.5 * err_free
    bid = fm.FlowMixerPolicy(
        fm.FlowMixerConfig(**{**TINY.__dict__, "rtc_method": "bid"}),
        policy.action_space,
        fm.identity_normalizer(TINY),
    )
    bid.model.load_state_dict(policy.model.state_dict())
    assert bid.infer(_obs(8), guide).shape == (8, 8, 2)


def test_shipped_checkpoint_normalizes_with_its_buffers():
    """The stats travel as obs_mean/obs_std/action_mean/action_std buffers; the policy's
    normalizer is (x - mean) / std with them, and its loss is the flow core's."""
    from pathlib import Path

    import vlash

    path = Path(vlash.__file__).parent / "assets" / "goalie-delta-offsets"
    from vlash.policies import pretrained

    policy, _ = pretrained.load(path)
    sd = policy.state_dict()
    assert not torch.equal(
        sd["obs_std"], torch.ones(6)
    )  # the loaded statistics, not the placeholder
    norm = policy.normalizer
    assert norm.eps == 0.0
    obs = torch.randn(5, 6)
    assert torch.equal(norm.normalize(fm.OBS, obs), (obs - sd["obs_mean"]) / sd["obs_std"])
    a = torch.randn(5, 8, 2) * 0.1
    assert torch.equal(
        norm.unnormalize(features.ACTION, a), a * sd["action_std"] + sd["action_mean"]
    )
    # loss by hand: normalize, noise then time from the policy's generator, flow_loss
    policy.generator.manual_seed(3)
    loss = policy.loss(obs, a)
    g = torch.Generator().manual_seed(3)
    an = (a - sd["action_mean"]) / sd["action_std"]
    eps = torch.randn(an.shape, generator=g)
    t = 1.0 - (torch.rand(5, generator=g) ** (1 / 1.5) * (1 - 1e-3) + 1e-3)
    on = (obs - sd["obs_mean"]) / sd["obs_std"]
    with torch.no_grad():
        v = policy.model((1 - t)[:, None, None] * eps + t[:, None, None] * an, t, on)
    torch.testing.assert_close(loss.detach(), ((v - (an - eps)) ** 2).mean())


def test_make_policy_floors_the_std_at_1e3():
    eps = _episodes(3)
    for e in eps:
        e.env_state[:] = 0.25  # a constant feature: std 0 -> floored
    policy = make_policy(eps, ActionSpace.delta(2), TINY)
    obs = np.concatenate([np.concatenate([e.state, e.env_state], 1) for e in eps])
    expected = torch.as_tensor(np.maximum(obs.std(0), 1e-3), dtype=torch.float32)
    assert torch.equal(policy.obs_std, expected) and policy.obs_std[-1].item() == pytest.approx(
        1e-3
    )
