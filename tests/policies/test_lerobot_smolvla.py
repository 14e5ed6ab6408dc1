"""SmolVLA through the adapter: a tiny random SmolVLM (config + tokenizer written offline)."""

import sys
from pathlib import Path

import pytest
import torch

pytest.importorskip("transformers")
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig  # noqa: E402
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "policies"))
from tiny_smolvlm import write_tiny_smolvlm  # noqa: E402

from vlash.core import features  # noqa: E402
from vlash.policies import lerobot_adapters as la  # noqa: E402
from vlash.policies import packed_flow  # noqa: E402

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


def _batch(b=2, n=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    lang_mask = torch.ones(b, 5, dtype=torch.bool)
    lang_mask[1, 3:] = False
    return {
        "observation.images.top": torch.rand(b, 3, 32, 32, generator=g),
        la.OBS_LANGUAGE_TOKENS: torch.randint(6, 90, (b, 5), generator=g),
        la.OBS_LANGUAGE_ATTENTION_MASK: lang_mask,
        features.STATE: torch.randn(b, n, 3, generator=g),
        features.ACTION: torch.randn(b, n, H, A, generator=g),
    }


def test_packed_loss_equals_per_offset_and_native_smolvla_loss(smolvla):
    module = la.LeRobotTrainable(smolvla)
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
    module = la.LeRobotTrainable(smolvla)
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
