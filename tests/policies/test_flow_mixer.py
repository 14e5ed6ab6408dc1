import numpy as np
import torch

from vlash.core import features
from vlash.core.action_space import ActionSpace
from vlash.policies import flow_mixer as fm
from vlash.runtime.interfaces import ChunkPolicy, RTCGuidance

TINY = fm.FlowMixerConfig(
    state_dim=2, env_dim=1, action_dim=2, width=16, num_blocks=2, token_hidden=8, channel_hidden=32
)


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
        eps.append(fm.Episode(np.array(states), np.full((length, 1), goal), np.array(actions)))
    return eps


def _obs(b=4):
    return {
        features.STATE: np.zeros((b, 2)),
        features.ENV_STATE: np.full((b, 1), 0.5),
    }


def test_protocol_and_shapes():
    policy = fm.make_policy(_episodes(4), ActionSpace.delta(2), TINY)
    assert isinstance(policy, ChunkPolicy) and policy.supports_rtc and policy.horizon == 8
    chunk = policy.infer(_obs())
    assert chunk.shape == (4, 8, 2) and chunk.dtype == np.float64 and np.isfinite(chunk).all()


def test_training_learns_the_demonstrated_chunks():
    eps = _episodes()
    policy = fm.make_policy(eps, ActionSpace.delta(2), TINY)
    losses = fm.fit(policy, eps, steps=100, batch_size=32, lr=1e-2, max_offset=2)
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:20])
    chunk = policy.infer(_obs(64))
    expected = np.clip(0.3 * 0.5, -0.1, 0.1)  # first action from state 0 toward goal 0.5
    assert abs(np.median(chunk[:, 0]) - expected) < 0.05


def test_rtc_guidance_inpaints_the_frozen_prefix():
    torch.manual_seed(0)
    policy = fm.make_policy(_episodes(4), ActionSpace.delta(2), TINY)  # untrained: far off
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
        fm.Stats(np.zeros(3), np.ones(3), np.zeros(2), np.ones(2)),
    )
    bid.model.load_state_dict(policy.model.state_dict())
    assert bid.infer(_obs(8), guide).shape == (8, 8, 2)
