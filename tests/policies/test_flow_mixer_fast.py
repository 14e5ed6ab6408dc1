"""The flow mixer's fused inference paths equal the reference Euler sampler, and the numpy
kernel follows the weights when they change in place (training, load_state_dict)."""

import numpy as np
import torch

from vlash.core import flow
from vlash.core.action_space import ActionSpace
from vlash.policies import flow_mixer as fm


def _policy(seed=0):
    torch.manual_seed(seed)
    cfg = fm.FlowMixerConfig(state_dim=2, env_dim=3, action_dim=2, width=32, channel_hidden=64)
    policy = fm.FlowMixerPolicy(cfg, ActionSpace.delta(2), fm.identity_normalizer(cfg))
    for b in policy.model.blocks:  # modulation starts at zero: make it matter
        torch.nn.init.normal_(b.modulation.weight, std=0.2)
        torch.nn.init.normal_(b.modulation.bias, std=0.2)
    return policy


def test_fused_and_numpy_sampling_equal_the_reference():
    model = _policy().model
    obs, noise = torch.randn(5, 5), torch.randn(5, 8, 2)
    with torch.no_grad():
        ref = flow.euler_sample(lambda x, t: model(x, t, obs), noise, 5)
        fused = model.euler_sample(noise, obs, 5)
        npy = model.numpy_sample(noise, obs, 5)
        npy3 = model.numpy_sample(noise, obs, 3)
        ref3 = flow.euler_sample(lambda x, t: model(x, t, obs), noise, 3)
    torch.testing.assert_close(fused, ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(npy, ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(npy3, ref3, atol=1e-5, rtol=1e-5)


def test_numpy_kernel_follows_in_place_weight_updates():
    policy, other = _policy(0), _policy(1)
    obs = {"observation.state": np.zeros((1, 2)), "observation.environment_state": np.ones((1, 3))}
    policy.infer(obs)  # builds the kernel
    policy.load_state_dict(other.state_dict())
    policy.generator.manual_seed(3)
    other.generator.manual_seed(3)
    np.testing.assert_allclose(policy.infer(obs), other.infer(obs), atol=1e-6)
    with torch.no_grad():
        policy.model.action_out.bias.add_(1.0)
    policy.generator.manual_seed(3)
    assert not np.allclose(policy.infer(obs), other.infer(obs), atol=1e-3)
