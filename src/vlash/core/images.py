"""Camera images from observations to model tensors, written once.

Robots and datasets hand images as uint8 [B, H, W, 3] (simulators, cameras) or as float
[B, 3, H, W] already in [0, 1] (LeRobot datasets); models take float [B, 3, H, W] in [0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from vlash.core import features as _features


def image_keys(batch: Mapping[str, Any]) -> list[str]:
    """The camera keys (``observation.images.*``, without their ``*_is_pad`` flags), sorted."""
    return sorted(
        k for k in batch if k.startswith(_features.IMAGES_PREFIX) and not k.endswith("_is_pad")
    )


def to_float_images(
    images: Any,
    size: int | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """uint8 [B, H, W, 3] (or uint8 [B, 3, H, W]) / 255, or float [B, 3, H, W] as is ->
    float32 [B, 3, H, W] in [0, 1]; with `size`, bilinearly resized to size x size."""
    im = images if isinstance(images, Tensor) else torch.as_tensor(np.asarray(images))
    if im.dtype == torch.uint8:
        im = im.float() / 255.0
        if im.shape[-1] == 3:
            im = im.permute(0, 3, 1, 2)
    im = im.float()
    if device is not None:
        im = im.to(device)
    if size is not None and im.shape[-2:] != (size, size):
        im = F.interpolate(im, size=(size, size), mode="bilinear", align_corners=False)
    return im
