import numpy as np
import pytest
import torch

from vlash.core.normalize import Normalizer

STATS = {
    "observation.state": {"mean": [0.1, -0.2, 3.0], "std": [1.5, 0.0, 2e-7], "min": [0, 0, 0]},
    "action": {"mean": [5.0, -1.0], "std": [0.01, 3.3]},
}


def _f32(x):
    return np.asarray(x, dtype=np.float32)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_small_vla_rule_is_std_plus_1e6_bit_exactly(dtype):
    norm = Normalizer.from_stats(STATS)  # the default rule: eps 1e-6, no floor
    x = torch.randn(4, 3, dtype=dtype)
    mean, std = (
        torch.as_tensor(_f32(STATS["observation.state"][k]), dtype=dtype) for k in ("mean", "std")
    )
    assert torch.equal(norm.normalize("observation.state", x), (x - mean) / (std + 1e-6))
    a = torch.randn(2, 5, 2, dtype=dtype)
    am, ast = (torch.as_tensor(_f32(STATS["action"][k]), dtype=dtype) for k in ("mean", "std"))
    assert torch.equal(norm.unnormalize("action", a), a * (ast + 1e-6) + am)
    torch.testing.assert_close(norm.unnormalize("action", norm.normalize("action", a)), a)


def test_flow_mixer_rule_floors_std_at_1e3_without_eps_bit_exactly():
    rng = np.random.default_rng(0)
    data = rng.normal(size=(50, 3)) * np.array([1.0, 1e-5, 2.0])  # dim 1 below the floor
    norm = Normalizer.fit({"obs": data}, eps=0.0, std_floor=1e-3)
    mean = torch.as_tensor(data.mean(0), dtype=torch.float32)
    std = torch.as_tensor(np.maximum(data.std(0), 1e-3), dtype=torch.float32)
    assert std[1].item() == pytest.approx(1e-3)
    x = torch.as_tensor(rng.normal(size=(7, 3)), dtype=torch.float32)
    assert torch.equal(norm.normalize("obs", x), (x - mean) / std)
    assert torch.equal(norm.unnormalize("obs", x), x * std + mean)
    torch.testing.assert_close(norm.unnormalize("obs", norm.normalize("obs", x)), x)


def test_stats_round_trip_and_identity():
    norm = Normalizer.from_stats(STATS, eps=0.0, std_floor=1e-3)
    assert norm.to_stats()["observation.state"]["std"] == _f32([1.5, 1e-3, 1e-3]).tolist()
    assert set(norm.to_stats()["observation.state"]) == {"mean", "std"}
    again = Normalizer.from_stats(norm.to_stats(), eps=0.0)
    for key in STATS:
        assert np.array_equal(again.features[key].mean, norm.features[key].mean)
        assert np.array_equal(again.features[key].std, norm.features[key].std)
    ident = Normalizer.identity({"action": 2}, eps=0.0)
    x = torch.randn(3, 2)
    assert torch.equal(ident.normalize("action", x), x)
    with pytest.raises(KeyError, match="no statistics"):
        ident.normalize("observation.state", x)
