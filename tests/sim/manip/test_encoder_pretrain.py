"""Pre-training the keypoint encoder on simulator labels, and loading it for fine-tuning."""

from __future__ import annotations

import os

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco is imported
pytest.importorskip("mujoco")

from vlash.policies import small_vla  # noqa: E402
from vlash.sim.manip import encoder_pretrain  # noqa: E402
from vlash.sim.manip.tasks import rendering_available  # noqa: E402

pytestmark = pytest.mark.skipif(not rendering_available(), reason="no offscreen GL (EGL)")

CONFIG = small_vla.SmallVLAConfig(
    image_size=24, patch_size=8, width=16, encoder="keypoints", keypoints=4, stem_channels=8,
    state_dim=6, action_dim=6,
)  # fmt: skip


def test_frames_carry_every_objects_position():
    frames = encoder_pretrain.collect_frames(("pick_place", "sort"), 1, 2, 20, 24, seed=0)
    x, y = frames["pick_place"]
    assert x.shape[1:] == (3, 24, 24) and float(x.min()) >= 0.0 and float(x.max()) <= 1.0
    assert y.shape == (len(x), 4)  # one cube, one pad: x, y each
    assert frames["sort"][1].shape[1] == 8  # two cubes, two pads


def test_pretraining_lowers_the_error_and_loads_into_a_policy(tmp_path):
    from safetensors.torch import save_file

    frames = encoder_pretrain.collect_frames(("pick_place",), 1, 4, 4, 24, seed=0)
    _, before = encoder_pretrain.pretrain(CONFIG, frames, steps=1, seed=0)
    weights, after = encoder_pretrain.pretrain(CONFIG, frames, steps=150, seed=0)
    assert after["pick_place"] < before["pick_place"]
    assert weights and all(k.startswith(small_vla.ENCODER_PREFIXES) for k in weights)
    save_file(weights, str(tmp_path / "enc.safetensors"))
    model = small_vla.SmallVLA(CONFIG)
    small_vla.load_encoder(model, tmp_path / "enc.safetensors")
    for k, v in weights.items():
        assert torch.equal(model.state_dict()[k], v)
    other = small_vla.SmallVLA(small_vla.SmallVLAConfig(image_size=24, width=16, encoder="conv"))
    with pytest.raises(ValueError, match="encoder file"):
        small_vla.load_encoder(other, tmp_path / "enc.safetensors")
    with pytest.raises(ValueError, match="encoder='keypoints'"):
        encoder_pretrain.pretrain(small_vla.SmallVLAConfig(encoder="conv"), frames, steps=1)
