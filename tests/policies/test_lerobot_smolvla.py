"""SmolVLA through the adapter: a tiny random SmolVLM (config + tokenizer written offline)."""

import pytest
import torch

pytest.importorskip("transformers")
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig  # noqa: E402
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy  # noqa: E402

from tests.policies.packed_checks import assert_no_cross_branch_leakage, lerobot_batch  # noqa: E402
from tests.policies.tiny_smolvlm import write_tiny_smolvlm  # noqa: E402
from vlash.core import features  # noqa: E402
from vlash.training import lerobot as tl  # noqa: E402

H, A = 4, 8


@pytest.fixture(scope="module")
def smolvla(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny_smolvlm")
    write_tiny_smolvlm(d)
    torch.manual_seed(0)
    cfg = SmolVLAConfig(
        vlm_model_name=str(d),
        load_vlm_weights=False,
        chunk_size=H,
        n_action_steps=H,
        max_state_dim=8,
        max_action_dim=A,
        resize_imgs_with_padding=(32, 32),
        num_vlm_layers=4,
        device="cpu",
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (3,)),
            "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (A,))},
    )
    assert cfg.attention_mode == "cross_attn"  # SmolVLA's default: cross- and self-attention layers
    return SmolVLAPolicy(cfg).eval()


def _batch():
    return lerobot_batch(H, A, vocab=(6, 90))


def test_packed_loss_equals_per_offset_and_native_smolvla_loss(smolvla):
    module = tl.LeRobotTrainable(smolvla)
    batch = _batch()
    noise = torch.randn(2, 3, H, A)
    t = torch.rand(2, 3) * 0.9 + 0.05
    with torch.no_grad():
        packed = module.flow_loss(batch, noise, t)
        singles = []
        for i in range(3):
            one = dict(
                batch,
                **{
                    features.STATE: batch[features.STATE][:, i],
                    features.ACTION: batch[features.ACTION][:, i],
                },
            )
            out = module.flow_loss(one, noise[:, i : i + 1], t[:, i : i + 1])
            singles.append(out.loss)
            x = module.inputs(one)
            native = smolvla.model.forward(
                *x["observation"], x["state"][:, 0], x["actions"][:, 0], noise[:, i], 1.0 - t[:, i]
            )
            torch.testing.assert_close(
                native.mean(dim=(1, 2)), packed.per_branch[:, i], rtol=1e-4, atol=1e-5
            )
            torch.testing.assert_close(
                out.per_branch[:, 0], packed.per_branch[:, i], rtol=1e-4, atol=1e-5
            )
    torch.testing.assert_close(packed.loss, torch.stack(singles).mean(), rtol=1e-4, atol=1e-5)


def test_no_cross_branch_gradient_leakage(smolvla):
    assert_no_cross_branch_leakage(tl.LeRobotTrainable(smolvla), _batch())
