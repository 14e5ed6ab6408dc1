"""pi0.5 through the adapter (tiny random config, built offline like the pi0 test)."""

import copy

import pytest
import torch

pytest.importorskip("transformers")
from lerobot.policies.pi05 import modeling_pi05  # noqa: E402
from lerobot.policies.pi05.configuration_pi05 import PI05Config  # noqa: E402

from tests.policies.tiny_pi import build_tiny_pi  # noqa: E402
from vlash.core import features  # noqa: E402
from vlash.policies import lerobot_adapters as la  # noqa: E402
from vlash.policies import packed_flow  # noqa: E402

H, A, WIDTH = 4, 8, 64


@pytest.fixture(scope="module")
def pi05():
    return build_tiny_pi(
        modeling_pi05,
        PI05Config,
        "PI05Policy",
        horizon=H,
        action_dim=A,
        max_state_dim=8,
        width=WIDTH,
    )


def _batch(b=2, n=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(b, 6, dtype=torch.bool)
    mask[0, 4:] = False
    return {
        "observation.images.top": torch.rand(b, 3, 32, 32, generator=g),
        la.OBS_LANGUAGE_TOKENS: torch.randint(0, 1000, (b, 6), generator=g),
        la.OBS_LANGUAGE_ATTENTION_MASK: mask,
        features.STATE: torch.randn(b, n, 3, generator=g),
        features.ACTION: torch.randn(b, n, H, A, generator=g),
    }


@pytest.mark.parametrize("projection", [False, True])
def test_packed_loss_equals_native_pi05_per_branch(pi05, projection):
    module = la.LeRobotTrainable(pi05, pi05_state_projection=projection)
    batch = _batch()
    noise = torch.randn(2, 3, H, A)
    t = torch.rand(2, 3) * 0.9 + 0.05
    with torch.no_grad():
        packed = module.flow_loss(batch, noise, t)
        x = module.inputs(batch)
        for i in range(3):
            # zero-initialized projection: exactly LeRobot's own pi0.5 loss on each branch
            native = pi05.model.forward(
                *x["observation"], x["actions"][:, i], noise[:, i], 1.0 - t[:, i]
            )
            torch.testing.assert_close(
                native.mean(dim=(1, 2)), packed.per_branch[:, i], rtol=1e-4, atol=1e-5
            )
    singles = [
        module.flow_loss(
            dict(
                batch,
                **{
                    features.STATE: batch[features.STATE][:, i],
                    features.ACTION: batch[features.ACTION][:, i],
                },
            ),
            noise[:, i : i + 1],
            t[:, i : i + 1],
        ).loss
        for i in range(3)
    ]
    torch.testing.assert_close(packed.loss, torch.stack(singles).mean(), rtol=1e-4, atol=1e-5)


def test_state_projection_makes_offset_state_count_without_leakage(pi05):
    pi05 = copy.deepcopy(pi05)
    for name, p in pi05.named_parameters():
        if "dense" in name:  # LeRobot zero-initializes the adaRMS modulation; pretend it is trained
            torch.nn.init.normal_(p, std=0.1)
    module = la.LeRobotTrainable(pi05, pi05_state_projection=True)
    torch.nn.init.normal_(module.state_projection.weight, std=0.5)
    x = module.inputs(_batch())
    state = x["state"].clone().requires_grad_(True)
    noise = torch.randn(x["actions"].shape, requires_grad=True)
    out = packed_flow.packed_flow_loss(
        module.backbone, x["observation"], state, x["actions"], noise=noise, time=torch.rand(2, 3)
    )
    for i in range(3):
        gs, gn = torch.autograd.grad(out.per_branch[:, i].sum(), (state, noise), retain_graph=True)
        for j in range(3):
            if i == j:
                assert gs[:, j].abs().sum() > 0 and gn[:, j].abs().sum() > 0
            else:
                assert torch.count_nonzero(gs[:, j]) == 0 and torch.count_nonzero(gn[:, j]) == 0
    assert module.state_projection.weight in set(module.parameters())
