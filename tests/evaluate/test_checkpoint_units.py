"""Checkpoints round-trip every action space: mixed kinds, effort dims, the state map,
scales, bounds and hold values; a vlash.json written before the units existed still loads."""

import json

import numpy as np
import pytest

from tests.fixtures.scaled_reach import SPACE
from vlash.core.action_space import ActionSpace
from vlash.policies import flow_mixer as fm
from vlash.policies import pretrained

SPACES = [
    ActionSpace.delta(2),
    SPACE,
    ActionSpace(
        kinds=("delta", "absolute", "discrete", "effort"),
        state_dim=5,
        state_source=(1, 0, None, 2, None),
        scale=(0.5, 2.0, 1.0, 1.0),
        low=(-1.0, float("-inf"), 0.0, -1.0),
        high=(1.0, float("inf"), 1.0, 1.0),
        hold=(None, None, 0.0, -1.0),
        gain=(1.0, 0.4, 1.0, 1.0),
    ),
]


@pytest.mark.parametrize("space", SPACES, ids=["plain", "scaled_effort", "mixed_all"])
def test_flow_mixer_checkpoint_round_trips_the_action_space(tmp_path, space):
    cfg = fm.FlowMixerConfig(
        state_dim=space.state_dim,
        env_dim=0,
        action_dim=space.action_dim,
        width=16,
        num_blocks=1,
        token_hidden=8,
        channel_hidden=16,
    )
    policy = fm.FlowMixerPolicy(cfg, space, fm.identity_normalizer(cfg))
    meta = pretrained.PolicyMeta("flow_mixer", cfg.horizon, space)
    pretrained.save(policy, tmp_path / "ckpt", meta)
    again, meta2 = pretrained.load(tmp_path / "ckpt")
    assert meta2.action_space == space and again.action_space == space
    obs = {"observation.state": np.zeros((1, space.state_dim))}
    assert again.infer(obs).shape == (1, cfg.horizon, space.action_dim)


def test_old_vlash_json_without_units_loads_unitless():
    old = {
        "policy_type": "flow_mixer",
        "horizon": 8,
        "action_space": {"kinds": ["delta", "delta"], "state_dim": 2, "state_source": [0, 1]},
        "trained_offsets": [0],
        "format_version": 1,
    }
    meta = pretrained.PolicyMeta.from_dict(json.loads(json.dumps(old)))
    assert meta.action_space == ActionSpace.delta(2)
    assert not meta.action_space.has_units
