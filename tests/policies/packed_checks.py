"""Shared pieces of the LeRobot adapter tests (pi0, pi0.5, SmolVLA): a packed batch and
the check that no offset branch sees another's state or noise."""

import torch

from vlash.core import features
from vlash.policies import lerobot_adapters as la
from vlash.policies import packed_flow
from vlash.training import lerobot as tl


def lerobot_batch(
    horizon, action_dim, *, prompt_len=5, padded=(1, 3), vocab=(0, 1000), b=2, n=3, seed=0
):
    """A packed batch of b samples x n offset branches; prompt row padded[0] is padded from
    token padded[1] on."""
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(b, prompt_len, dtype=torch.bool)
    mask[padded[0], padded[1] :] = False
    return {
        "observation.images.top": torch.rand(b, 3, 32, 32, generator=g),
        la.OBS_LANGUAGE_TOKENS: torch.randint(*vocab, (b, prompt_len), generator=g),
        la.OBS_LANGUAGE_ATTENTION_MASK: mask,
        features.STATE: torch.randn(b, n, 3, generator=g),
        features.ACTION: torch.randn(b, n, horizon, action_dim, generator=g),
    }


def assert_no_cross_branch_leakage(module: tl.LeRobotTrainable, batch: dict) -> None:
    """Each branch's loss has a gradient w.r.t. its own state and noise and exactly none
    w.r.t. any other branch's."""
    x = module.inputs(batch)
    n = x["state"].shape[1]
    state = x["state"].clone().requires_grad_(True)
    noise = torch.randn(x["actions"].shape, requires_grad=True)
    out = packed_flow.packed_flow_loss(
        module.backbone, x["observation"], state, x["actions"], noise=noise, time=torch.rand(2, n)
    )
    for i in range(n):
        gs, gn = torch.autograd.grad(out.per_branch[:, i].sum(), (state, noise), retain_graph=True)
        for j in range(n):
            if i == j:
                assert gs[:, j].abs().sum() > 0 and gn[:, j].abs().sum() > 0
            else:
                assert torch.count_nonzero(gs[:, j]) == 0 and torch.count_nonzero(gn[:, j]) == 0
