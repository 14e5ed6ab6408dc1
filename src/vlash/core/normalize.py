"""Mean/std normalization of named features, one class for every vlash policy.

x_norm = (x - mean) / (std + eps), with std floored at `std_floor` when the normalizer is
built (a constant feature then does not blow up). The two rules in use:

    small VLA:   eps = 1e-6, no floor           (x - mean) / (std + 1e-6)
    flow mixer:  eps = 0, std_floor = 1e-3      (x - mean) / max(std, 1e-3)

Statistics are kept as float32 numpy arrays and cast to the input's dtype and device at
every call, so float64 inputs are normalized in float64. LeRobot policies keep LeRobot's
own processor pipeline and do not use this.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

DEFAULT_EPS = 1e-6


@dataclass(frozen=True, eq=False)
class FeatureStats:
    """Per-dimension statistics of one feature: mean and (already floored) std, float32."""

    mean: np.ndarray
    std: np.ndarray


@dataclass(frozen=True, eq=False)
class Normalizer:
    """features: key (e.g. ``observation.state``) -> its statistics; eps: added to std at
    every call (0: divide by std itself)."""

    features: Mapping[str, FeatureStats]
    eps: float = DEFAULT_EPS

    @classmethod
    def from_stats(
        cls,
        stats: Mapping[str, Mapping[str, Any]],
        *,
        eps: float = DEFAULT_EPS,
        std_floor: float | None = None,
    ) -> Normalizer:
        """From {key: {"mean": ..., "std": ...}} (a dataset's statistics, or `to_stats`'s
        output); other entries of a key (min, max, ...) are ignored."""
        features = {}
        for key, s in stats.items():
            std = np.asarray(s["std"])
            if std_floor is not None:
                std = np.maximum(std, std_floor)
            features[key] = FeatureStats(
                mean=np.asarray(s["mean"], dtype=np.float32),
                std=np.asarray(std, dtype=np.float32),
            )
        return cls(features, eps)

    @classmethod
    def fit(
        cls,
        data: Mapping[str, np.ndarray],
        *,
        eps: float = DEFAULT_EPS,
        std_floor: float | None = None,
    ) -> Normalizer:
        """Statistics over the leading axis of each [N, D] array."""
        stats = {k: {"mean": x.mean(0), "std": x.std(0)} for k, x in data.items()}
        return cls.from_stats(stats, eps=eps, std_floor=std_floor)

    @classmethod
    def identity(cls, dims: Mapping[str, int], *, eps: float = DEFAULT_EPS) -> Normalizer:
        """Zero mean, unit std for each key of the given size."""
        return cls(
            {
                k: FeatureStats(np.zeros(d, np.float32), np.ones(d, np.float32))
                for k, d in dims.items()
            },
            eps,
        )

    def to_stats(self) -> dict[str, dict[str, list[float]]]:
        """JSON-ready {key: {"mean": [...], "std": [...]}} (`from_stats` reads it back)."""
        return {
            k: {"mean": f.mean.tolist(), "std": f.std.tolist()} for k, f in self.features.items()
        }

    def _stats(self, key: str, like: Tensor) -> tuple[Tensor, Tensor]:
        if key not in self.features:
            raise KeyError(f"no statistics for {key!r}; have {sorted(self.features)}")
        f = self.features[key]
        mean = torch.as_tensor(f.mean, dtype=like.dtype, device=like.device)
        std = torch.as_tensor(f.std, dtype=like.dtype, device=like.device)
        return mean, (std + self.eps if self.eps else std)

    def normalize(self, key: str, x: Tensor) -> Tensor:
        mean, scale = self._stats(key, x)
        return (x - mean) / scale

    def unnormalize(self, key: str, x: Tensor) -> Tensor:
        mean, scale = self._stats(key, x)
        return x * scale + mean
