"""pi0.5 through the adapter (tiny random config, built offline like the pi0 test)."""

import copy

import pytest
import torch

pytest.importorskip("transformers")
from lerobot.policies.pi05 import modeling_pi05  # noqa: E402
from lerobot.policies.pi05.configuration_pi05 import PI05Config  # noqa: E402

from tests.policies.packed_checks import assert_no_cross_branch_leakage, lerobot_batch  # noqa: E402
from tests.policies.tiny_pi import build_tiny_pi  # noqa: E402
from vlash.core import features  # noqa: E402
from vlash.training import lerobot as tl  # noqa: E402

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


def _batch():
    return lerobot_batch(H, A, prompt_len=6, padded=(0, 4))


@pytest.mark.parametrize("projection", [False, True])
def test_packed_loss_equals_native_pi05_per_branch(pi05, projection):
    module = tl.LeRobotTrainable(pi05, pi05_state_projection=projection)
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
    module = tl.LeRobotTrainable(pi05, pi05_state_projection=True)
    torch.nn.init.normal_(module.state_projection.weight, std=0.5)
    assert_no_cross_branch_leakage(module, _batch())
    assert module.state_projection.weight in set(module.parameters())
