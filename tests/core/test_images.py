import numpy as np
import torch

from vlash.core import images


def test_uint8_hwc_and_float_chw_agree():
    rng = np.random.default_rng(0)
    u8 = rng.integers(0, 256, size=(2, 12, 10, 3), dtype=np.uint8)
    chw = u8.transpose(0, 3, 1, 2).astype(np.float32) / 255.0
    a, b = images.to_float_images(u8), images.to_float_images(chw)
    assert a.shape == (2, 3, 12, 10) and a.dtype == torch.float32
    assert torch.equal(a, b)
    assert torch.equal(images.to_float_images(torch.as_tensor(u8)), a)  # tensors as arrays
    assert a.min() >= 0 and a.max() <= 1
    # resized the same way, to size x size
    ra, rb = images.to_float_images(u8, size=8), images.to_float_images(chw, size=8)
    assert ra.shape == (2, 3, 8, 8) and torch.equal(ra, rb)
    # uint8 CHW is scaled but not permuted
    assert torch.equal(images.to_float_images(u8.transpose(0, 3, 1, 2)), a)


def test_image_keys_skip_padding_flags():
    batch = {"observation.images.b": 0, "observation.images.a": 0, "observation.images.a_is_pad": 0}
    assert images.image_keys({**batch, "observation.state": 0}) == [
        "observation.images.a",
        "observation.images.b",
    ]
