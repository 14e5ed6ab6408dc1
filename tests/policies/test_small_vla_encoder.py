"""The small VLA's image encoders: linear patches (the default), the conv stem the
image-observation sim checkpoints use, and the spatial-softmax keypoints of the
manipulation checkpoints."""

import pytest
import torch

from vlash.policies import small_vla


@pytest.mark.parametrize("encoder", ["patch", "conv", "keypoints"])
def test_encoders_embed_images_to_one_token_per_patch(encoder):
    cfg = small_vla.SmallVLAConfig(image_size=32, patch_size=8, width=16, encoder=encoder)
    model = small_vla.SmallVLA(cfg)
    ids, valid = model.tokenizer(["block the puck"] * 2)
    tokens, mask = model.embed_prefix(torch.rand(2, 1, 3, 32, 32), ids, valid)
    assert tokens.shape == (2, cfg.prefix_len, 16) and mask[:, : cfg.num_image_tokens].all()
    stem_keys = [k for k in model.state_dict() if k.startswith("stem.")]
    assert bool(stem_keys) == (encoder != "patch")  # patch: the shipped state-dict layout
    keypoints = cfg.keypoints if encoder == "keypoints" else 0
    assert cfg.num_image_tokens == 16 + keypoints


def test_keypoints_are_the_expected_position_of_their_feature_map():
    """A sharp map peaked at one pixel gives that pixel's coordinates in [-1, 1]: the token
    tells the transformer where an object is, finer than a patch."""
    head = small_vla.SpatialSoftmax(channels=1, keypoints=1)
    with torch.no_grad():
        head.proj.weight.fill_(1.0)
        head.proj.bias.zero_()
        head.log_temperature.fill_(-5.0)  # temperature e^-5: a near-argmax
    feats = torch.zeros(1, 1, 9, 17)
    feats[0, 0, 2, 12] = 1.0  # row 2 of 9, column 12 of 17
    yx = head(feats)[0, 0]
    torch.testing.assert_close(
        yx, torch.tensor([2 / 8 * 2 - 1, 12 / 16 * 2 - 1]), atol=1e-3, rtol=0
    )


def test_conv_stem_sees_a_single_pixel_change():
    torch.manual_seed(0)
    model = small_vla.SmallVLA(small_vla.SmallVLAConfig(width=16, encoder="conv"))
    ids, valid = model.tokenizer(["x"])
    a = torch.full((1, 1, 3, 32, 32), 0.9)
    b = a.clone()
    b[..., 3, 3] = 0.1  # a one-pixel object inside the first patch
    ta, _ = model.embed_prefix(a, ids, valid)
    tb, _ = model.embed_prefix(b, ids, valid)
    changed = (ta - tb).abs().sum(-1)[0] > 1e-6
    assert changed[0] and not changed[1:].any()  # only its patch's token moves


def test_unknown_encoder_is_refused():
    with pytest.raises(ValueError, match="unknown encoder"):
        small_vla.SmallVLA(small_vla.SmallVLAConfig(encoder="resnet"))  # type: ignore[arg-type]


def test_augment_shifts_images_and_noises_state_reproducibly():
    images = torch.rand(3, 1, 3, 12, 12)
    state = torch.zeros(3, 2, 6)
    inputs = {"images": images, "observation.state": state}

    def run(seed, noise, shift):
        return small_vla.augment(inputs, noise, shift, torch.Generator().manual_seed(seed))

    off = run(0, 0.0, 0)
    assert torch.equal(off["images"], images) and torch.equal(off["observation.state"], state)
    a, b = run(1, 0.5, 2), run(1, 0.5, 2)
    assert torch.equal(a["images"], b["images"]) and torch.equal(
        a["observation.state"], b["observation.state"]
    )
    assert 0.3 < float(a["observation.state"].std()) < 0.7
    # each image is a crop of itself padded by 2: some 8x8 window of the original appears
    for i in range(3):
        src, out = images[i, 0], a["images"][i, 0]
        assert any(
            torch.equal(out[:, 2 - dy : 10 - dy, 2 - dx : 10 - dx], src[:, 2:10, 2:10])
            for dy in range(-2, 3)
            for dx in range(-2, 3)
        )
    assert not torch.equal(run(2, 0.0, 2)["images"], images)  # some sample moved
