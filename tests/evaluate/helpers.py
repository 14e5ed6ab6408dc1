"""An untrained tiny flow-mixer checkpoint for `vlash eval` tests (its output is noise: the
tests check the command's plumbing, not success)."""

from pathlib import Path

from vlash.core.action_space import ActionSpace
from vlash.policies import flow_mixer as fm
from vlash.policies import pretrained


def tiny_flow_checkpoint(path: Path, space: ActionSpace, state_dim: int, env_dim: int) -> Path:
    cfg = fm.FlowMixerConfig(
        state_dim=state_dim,
        env_dim=env_dim,
        action_dim=space.action_dim,
        width=16,
        num_blocks=1,
        token_hidden=8,
        channel_hidden=16,
        num_steps=2,
    )
    policy = fm.FlowMixerPolicy(cfg, space, fm.identity_normalizer(cfg))
    pretrained.save(policy, path, pretrained.PolicyMeta("flow_mixer", 8, space))
    return path
