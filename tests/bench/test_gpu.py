"""`vlash bench gpu` at tiny size on CPU, and the exact-RTC velocity through LeRobot's pi0.5."""

from __future__ import annotations

import json

import pytest
import torch

pytest.importorskip("transformers")
from vlash.bench import gpu  # noqa: E402
from vlash.core import flow, rtc  # noqa: E402
from vlash.policies import lerobot_rtc  # noqa: E402


@pytest.fixture(scope="module")
def pi05():
    torch.manual_seed(0)
    return gpu.build_pi05(True, "cpu", "float32")


def _obs(policy, seed=0):
    state = torch.rand(1, gpu.STATE_DIM, generator=torch.Generator().manual_seed(seed)) * 2 - 1
    return gpu.observation(policy, "pi05", state, seed)


def test_velocity_fn_reproduces_lerobot_sampling(pi05):
    """Euler on v_vlash(x, t) = -denoise_step(x, 1 - t) from the same noise is LeRobot's sample."""
    obs = _obs(pi05)
    noise = torch.randn(1, pi05.config.chunk_size, pi05.config.max_action_dim)
    with torch.no_grad():
        images, masks = pi05._preprocess_images(obs)
        ref = pi05.model.sample_actions(
            images, masks, obs[lerobot_rtc.OBS_LANGUAGE_TOKENS],
            obs[lerobot_rtc.OBS_LANGUAGE_ATTENTION_MASK], noise=noise.clone(),
        )  # fmt: skip
        prefix = lerobot_rtc.encode_prefix(pi05, obs)
        ours = flow.euler_sample(lerobot_rtc.velocity_fn(pi05, prefix), noise.clone(), 10)
    torch.testing.assert_close(ours, ref, rtol=1e-4, atol=1e-5)
    # zero weights: no guidance, the guided sampler gives the plain sample
    h = pi05.config.chunk_size
    a = lerobot_rtc.action_dim(pi05)
    got = lerobot_rtc.guided_chunk(
        pi05, obs, torch.randn(1, h, a), torch.zeros(h), noise=noise.clone(), num_steps=10
    )
    torch.testing.assert_close(got, ref[..., :a], rtol=1e-4, atol=1e-5)


def test_rtc_vjp_matches_finite_differences(pi05):
    """guided - v = w(t) * J^T e, with J = d x1_hat / d x through LeRobot's denoiser: check
    d . J^T e against the central difference of e . x1_hat along a few directions d."""
    obs = _obs(pi05, seed=1)
    prefix = lerobot_rtc.encode_prefix(pi05, obs)
    v = lerobot_rtc.velocity_fn(pi05, prefix)
    h, amax = pi05.config.chunk_size, pi05.config.max_action_dim
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, h, amax, generator=g)
    t = torch.tensor([0.3])
    target = torch.randn(1, h, amax, generator=g)
    weights = torch.as_tensor(rtc.prefix_weights(h, 5, 25)).float()
    guided = rtc.guided_velocity(v, x, t, target, weights, beta=5.0)
    with torch.no_grad():
        v0 = v(x, t)
        x1 = x + 0.7 * v0
        err = (target - x1) * weights[:, None]
        vjp = (guided - v0) / rtc.guidance_weight(t, 5.0)
        assert vjp.abs().max() > 0
        # the VJP is not the identity approximation err (the denoiser's Jacobian matters)
        assert (vjp - err).abs().max() > 1e-3 * err.abs().max()
        eps = 1e-2
        for _ in range(4):
            d = torch.randn(x.shape, generator=g)
            plus = ((x + eps * d) + 0.7 * v(x + eps * d, t) - x1) * err
            minus = ((x - eps * d) + 0.7 * v(x - eps * d, t) - x1) * err
            fd = (plus.sum() - minus.sum()) / (2 * eps)
            torch.testing.assert_close((vjp * d).sum(), fd, rtol=2e-2, atol=2e-2 * fd.abs().item())


def test_sync_and_vlash_chunks(pi05):
    """Sync and VLASH are the same call; the observed state changes the pi0.5 prompt."""
    s = torch.zeros(1, gpu.STATE_DIM)
    sync = gpu.observation(pi05, "pi05", s, 0)
    vlash = gpu.observation(pi05, "pi05", s + 0.5, 0)
    assert not torch.equal(
        sync[lerobot_rtc.OBS_LANGUAGE_TOKENS], vlash[lerobot_rtc.OBS_LANGUAGE_TOKENS]
    )
    noise = torch.randn(1, pi05.config.chunk_size, pi05.config.max_action_dim)
    with torch.no_grad():
        a = pi05.predict_action_chunk(dict(sync), noise=noise)
        b = pi05.predict_action_chunk(dict(vlash), noise=noise)
    assert a.shape == b.shape == (1, pi05.config.chunk_size, gpu.STATE_DIM)
    assert torch.isfinite(a).all() and not torch.equal(a, b)


def test_tiny_run_writes_every_field(tmp_path):
    path = tmp_path / "gpu.json"
    argv = ["--tiny", "--json", str(path), "--calls", "2", "--no-compile"]
    assert gpu.main(argv) == 0
    r = json.loads(path.read_text())
    assert list(gpu.iter_errors(r)) == []
    assert {"torch", "cuda", "nvidia_smi"} <= set(r["environment"])
    for kind in ("pi05", "smolvla"):
        entry = r["models"][kind]
        assert entry["backbone"] and entry["params"] > 0
        eager = entry["inference"]["eager"]
        assert entry["inference"]["chunk_shape"] == [1, entry["chunk_size"], gpu.STATE_DIM]
        for key in ("sync", "vlash", "rtc"):
            assert eager[key]["p50_ms"] > 0 and eager[key]["p99_ms"] >= eager[key]["p50_ms"]
        assert eager["vlash_over_sync_p50"] > 0 and eager["rtc_over_sync_p50"] > 0
        rea = eager["reaction_p50"]
        assert rea["D_ms"] == 500.0
        assert rea["speedup"] == pytest.approx(rea["sync_D_plus_2L_ms"] / rea["vlash_2L_ms"])
        for regime in ("full", "lora"):
            res = entry["training"][regime]
            assert res["trainable_params"] > 0
            for dmax in (1, 2):
                row = res[f"dmax_{dmax}"]
                assert row["effective_batch"] == 2 * (dmax + 1)
                assert row["standard"]["step_ms_median"] > 0 and row["shared"]["step_ms_median"] > 0
                assert row["speedup"] > 0
        assert (
            entry["training"]["lora"]["trainable_params"]
            < entry["training"]["full"]["trainable_params"]
        )
    assert "pi05" in gpu.table(r)


def test_models_option_takes_the_comma_list_and_rejects_unknown_names(capsys):
    """--models pi05,smolvla (as before); an unknown name is a usage error now, exit 2."""
    cfg, path = gpu.parse_args(["--tiny", "--models", "smolvla", "--budget-s", "5"])
    assert (cfg.models, cfg.device, cfg.budget_s, path) == (("smolvla",), "cpu", 5.0, None)
    assert gpu.parse_args(["--models=pi05, smolvla"])[0].models == ("pi05", "smolvla")
    with pytest.raises(SystemExit) as e:
        gpu.parse_args(["--models", "pi0"])
    assert e.value.code == 2 and "pi0" in capsys.readouterr().err
