"""pi0 through the adapter on a tiny random configuration built offline (see tiny_pi.py)."""

import pytest
import torch

pytest.importorskip("transformers")
from lerobot.policies.pi0 import modeling_pi0  # noqa: E402
from lerobot.policies.pi0.configuration_pi0 import PI0Config  # noqa: E402

from tests.policies.packed_checks import assert_no_cross_branch_leakage, lerobot_batch  # noqa: E402
from tests.policies.tiny_pi import build_tiny_pi  # noqa: E402
from vlash.core import features  # noqa: E402
from vlash.training import lerobot as tl  # noqa: E402

H, A, S, WIDTH = 4, 8, 8, 64


@pytest.fixture(scope="module")
def pi0():
    return build_tiny_pi(
        modeling_pi0, PI0Config, "PI0Policy", horizon=H, action_dim=A, max_state_dim=S, width=WIDTH
    )


def _batch():
    return lerobot_batch(H, A)


def test_packed_loss_equals_per_offset_losses_and_lerobot_native_loss(pi0):
    module = tl.LeRobotTrainable(pi0)
    batch = _batch()
    b, n = 2, 3
    noise = torch.randn(b, n, H, A)
    t = torch.rand(b, n) * 0.9 + 0.05
    with torch.no_grad():
        packed = module.flow_loss(batch, noise, t)
        singles = []
        for i in range(n):
            one = dict(
                batch,
                **{
                    features.STATE: batch[features.STATE][:, i],
                    features.ACTION: batch[features.ACTION][:, i],
                },
            )
            out = module.flow_loss(one, noise[:, i : i + 1], t[:, i : i + 1])
            singles.append(out.loss)
            torch.testing.assert_close(
                out.per_branch[:, 0], packed.per_branch[:, i], rtol=1e-4, atol=1e-5
            )
            # LeRobot's own pi0 loss on the same branch (mirrored time), unpacked
            x = module.inputs(one)
            native = pi0.model.forward(
                *x["observation"], x["state"][:, 0], x["actions"][:, 0], noise[:, i], 1.0 - t[:, i]
            )
            torch.testing.assert_close(
                native.mean(dim=(1, 2)), packed.per_branch[:, i], rtol=1e-4, atol=1e-5
            )
    torch.testing.assert_close(packed.loss, torch.stack(singles).mean(), rtol=1e-4, atol=1e-5)


def test_no_cross_branch_gradient_leakage(pi0):
    assert_no_cross_branch_leakage(tl.LeRobotTrainable(pi0), _batch())


def test_trainable_forward_backward_with_padding_masks(pi0):
    module = tl.LeRobotTrainable(pi0).train()
    batch = _batch()
    pad = torch.zeros(2, 3, H, dtype=torch.bool)
    pad[0, 2] = True
    batch["action_is_pad"], batch["branch_valid"] = (
        pad,
        torch.tensor([[True, True, True], [True, False, True]]),
    )
    out = module(batch, seed=0)
    out["loss"].backward()
    assert out["valid_branches"].item() == 4
    assert pi0.model.action_out_proj.weight.grad.abs().sum() > 0
    pi0.zero_grad()
