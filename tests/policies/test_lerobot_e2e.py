"""pi0, pi0.5 and SmolVLA end to end with LeRobot's REAL pre/post-processors: a tiny checkpoint
(LeRobot's own processors, a tiny tokenizer passed by path) is fine-tuned a few steps with
offsets and shared observation through the real trainer, exported, reloaded with LeRobot's
`from_pretrained` and with `vlash.policies.pretrained.load`, and the deployed chunk equals
the trained model's own output on the same input and noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("transformers")
from lerobot.configs.policies import PreTrainedConfig  # noqa: E402
from lerobot.policies.factory import get_policy_class, make_pre_post_processors  # noqa: E402

from tests.policies.tiny_lerobot import IMAGE_KEY, tiny_gemma, write_checkpoint  # noqa: E402
from vlash.core import features, flow  # noqa: E402
from vlash.core.action_space import ActionSpace  # noqa: E402
from vlash.policies import lerobot_adapters as la  # noqa: E402
from vlash.policies import lerobot_rtc, packed_flow, pretrained  # noqa: E402
from vlash.runtime.interfaces import RTCGuidance  # noqa: E402
from vlash.training import trainer  # noqa: E402
from vlash.training.config import DatasetConfig, OptimizerConfig, PolicyConfig, TrainConfig  # noqa: E402

H, A, MAX_DIM = 4, 2, 8
KINDS = ("pi0", "pi05", "smolvla")


@pytest.fixture(scope="module", params=KINDS)
def trained(request, tmp_path_factory):
    kind = request.param
    root = tmp_path_factory.mktemp(kind)
    ckpt = write_checkpoint(kind, root / "base", horizon=H, state_dim=2, action_dim=A)
    tc = TrainConfig(
        policy=PolicyConfig(
            type=kind, pretrained_path=str(ckpt), horizon=H, pi05_state_projection=kind == "pi05"
        ),
        dataset=DatasetConfig(max_offset=2, synthetic_episodes=4, synthetic_length=12),
        optimizer=OptimizerConfig(lr=1e-4, warmup_steps=1),
        steps=2, batch_size=2, save_every=2, log_every=1, cpu=True,
        output_dir=str(root / "out"), progress=False,
    )  # fmt: skip
    with tiny_gemma(kind):
        res = trainer.train(tc)
        loaded, meta = pretrained.load(root / "out")
    return kind, res, loaded, meta, root / "out/checkpoints/000002/pretrained_model"


def _obs(b=2, seed=0):
    rng = np.random.default_rng(seed)
    return {
        features.STATE: rng.uniform(-0.8, 0.8, (b, 2)),
        IMAGE_KEY: rng.integers(0, 255, (b, 32, 32, 3), dtype=np.uint8),
        features.TASK: "reach the red target",
    }


def _trained_chunk(res, obs, noise) -> np.ndarray:
    """The trained module's own output: Euler over its training velocity (the packed backbone
    with one branch, LeRobot's preprocessor, the projected state for pi0.5), unnormalized by
    its postprocessor."""
    module = res.module.eval()
    chunk_policy = la.LeRobotChunkPolicy(
        module.base, module.preprocessor, module.postprocessor, None
    )
    raw = chunk_policy._raw_batch(obs)
    b = raw[features.STATE].shape[0]
    raw[features.STATE] = raw[features.STATE][:, None]
    raw[features.ACTION] = torch.zeros(b, 1, H, A)
    with torch.no_grad():
        x = module.inputs(raw)

        def v(x_t, t):
            if isinstance(module.backbone, la.Pi0Backbone):
                out = packed_flow.packed_velocity(
                    module.backbone, x["observation"], x["state"], x_t[:, None], t[:, None]
                )
            else:
                out = module.backbone(x["observation"], x["state"], x_t[:, None], t[:, None])
            return out[:, 0]

        steps = lerobot_rtc.num_steps_of(module.base)
        chunk = flow.euler_sample(v, noise.clone(), steps)[..., :A]
        return module.postprocessor(chunk).double().numpy()


def test_checkpoint_reloads_with_lerobot_and_carries_the_deployment_facts(trained):
    kind, res, loaded, meta, exported = trained
    assert len(res.losses) == 2 and np.isfinite(res.losses).all()
    # LeRobot's own resolution: the config's type -> the policy class (vlash_pi05 for a
    # pi0.5 with the state projection, registered by importing vlash or by the plugin)
    config = PreTrainedConfig.from_pretrained(str(exported))
    assert config.type == ("vlash_pi05" if kind == "pi05" else kind)
    with tiny_gemma(kind):
        reloaded = get_policy_class(config.type).from_pretrained(str(exported))
    trained_state = res.module.policy.state_dict()
    if kind == "pi05":
        projection = res.module.state_projection.state_dict()
        trained_state.update(
            {f"model.vlash_state_projection.{k}": v for k, v in projection.items()}
        )
    got = reloaded.state_dict()
    assert set(got) == set(trained_state)
    for k, v in got.items():
        torch.testing.assert_close(v, trained_state[k])
    pre, post = make_pre_post_processors(reloaded.config, pretrained_path=str(exported))
    assert pre(loaded._raw_batch(_obs()))[la.OBS_LANGUAGE_TOKENS].shape[0] == 2
    # the dataset's statistics (quantiles included) in the normalizer AND the unnormalizer
    norm = la.processor_step(pre, "NormalizerProcessorStep")._tensor_stats
    unnorm = la.processor_step(post, "UnnormalizerProcessorStep")._tensor_stats
    for key in ("mean", "std", "q01", "q99"):
        torch.testing.assert_close(norm["action"][key], unnorm["action"][key])
    assert norm["action"]["mean"].abs().max() > 0  # not the base checkpoint's unit statistics
    # what deployment reads from the checkpoint: offsets, action kinds, state <- action map
    assert meta.trained_offsets == (0, 1, 2)
    assert meta.action_space == ActionSpace.absolute(2) == loaded.action_space
    assert meta.action_space.kinds == ("absolute", "absolute")
    assert meta.action_space.state_source == (0, 1)
    assert loaded.supports_rtc and loaded.horizon == H
    assert not (exported / la.STATE_PROJECTION_FILE).exists()  # in the weights now
    assert (loaded.state_projection is not None) == (kind == "pi05")


def test_deployed_chunk_equals_the_trained_model_output(trained):
    kind, res, loaded, _, _ = trained
    obs = _obs(seed=1)
    noise = torch.randn(2, H, MAX_DIM, generator=torch.Generator().manual_seed(0))
    got = loaded.infer(obs, noise=noise)
    assert got.shape == (2, H, A) and np.isfinite(got).all()
    np.testing.assert_allclose(got, _trained_chunk(res, obs, noise), rtol=1e-4, atol=1e-4)
    # the staged call (per-stage latency for the runtime) gives the same chunk
    staged, stages = loaded.infer_staged(obs, noise=noise)
    np.testing.assert_array_equal(staged, got)
    assert list(stages) == ["preprocess", "inference", "postprocess"]
    assert all(v >= 0 for v in stages.values()) and stages["inference"] > 0


def test_rtc_with_zero_weights_is_the_plain_chunk_and_guidance_pulls_to_the_prefix(trained):
    _, _, loaded, _, _ = trained
    obs = _obs(seed=2)
    noise = torch.randn(2, H, MAX_DIM, generator=torch.Generator().manual_seed(1))
    plain = loaded.infer(obs, noise=noise)
    prev = plain + 0.5
    none_valid = RTCGuidance(prev, num_valid=0, delay=2, execution_horizon=1)
    np.testing.assert_allclose(loaded.infer(obs, none_valid, noise=noise), plain, atol=1e-4)
    rtc = RTCGuidance(prev, num_valid=H, delay=2, execution_horizon=1)
    guided = loaded.infer(obs, rtc, noise=noise)
    err = lambda c: np.abs(c[:, :2] - prev[:, :2]).mean()  # noqa: E731
    assert err(guided) < err(plain)


def test_pi05_state_projection_is_used_at_inference(trained):
    kind, _, loaded, _, _ = trained
    if kind != "pi05":
        pytest.skip("pi0.5 only")
    obs = _obs(seed=3)
    noise = torch.randn(2, H, MAX_DIM, generator=torch.Generator().manual_seed(2))
    base = loaded.infer(obs, noise=noise)
    proj = loaded.state_projection
    saved = {k: v.clone() for k, v in proj.state_dict().items()}
    try:
        with torch.no_grad():
            proj.weight.mul_(100.0).add_(0.1)
        assert np.abs(loaded.infer(obs, noise=noise) - base).max() > 1e-3
        with torch.no_grad():
            proj.weight.zero_()
            proj.bias.zero_()
        # a zero projection is exactly LeRobot's own pi0.5
        with torch.no_grad():
            batch = loaded.preprocessor(loaded._raw_batch(obs))
            ref = loaded.postprocessor(loaded.policy.predict_action_chunk(batch, noise=noise))
        np.testing.assert_allclose(
            loaded.infer(obs, noise=noise), ref.double().numpy(), rtol=1e-4, atol=1e-4
        )
    finally:
        proj.load_state_dict(saved)


@pytest.mark.parametrize("mode", ["vlash", "rtc"])
def test_vlash_run_dry_run_on_the_simulated_robot(trained, tmp_path, mode):
    """`vlash run --dry_run` deploys the trained checkpoint (offsets from the checkpoint) on
    the simulated LeRobot robot: it infers, sends nothing, and disconnects."""
    from tests.deploy.helpers import run_cli

    kind, _, _, _, exported = trained
    with tiny_gemma(kind):
        rc, report, robot = run_cli(
            exported, tmp_path, "--dry_run=true", f"--mode={mode}", "--execution_horizon=2"
        )
    assert rc == 0 and report["metrics"]["inferences"] >= 2
    assert report["counters"]["sent_to_robot"] == 0 and robot.sent == []
    assert not robot.is_connected
    if mode == "vlash":
        assert {i["offset"] for i in report["inferences"]} <= {0, 1, 2}


@pytest.mark.parametrize("trained", ["pi05"], indirect=True)
def test_lerobots_own_loading_of_a_pi05_export_gives_vlash_actions(trained):
    """The state projection travels with the export: LeRobot's config -> class resolution,
    `from_pretrained` and processors run the exported pi0.5 to the chunk vlash deploys (a
    plain pi0.5 silently ignored the projection before `vlash_pi05`)."""
    kind, _, loaded, _, exported = trained
    config = PreTrainedConfig.from_pretrained(str(exported))
    with tiny_gemma(kind):
        policy = get_policy_class(config.type).from_pretrained(str(exported))
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(exported))
    obs = _obs(seed=3)
    noise = torch.randn(2, H, MAX_DIM, generator=torch.Generator().manual_seed(2))
    batch = pre(loaded._raw_batch(obs))
    lerobot_chunk = post(policy.predict_action_chunk(batch, noise=noise.clone())).double().numpy()
    np.testing.assert_allclose(lerobot_chunk, loaded.infer(obs, noise=noise), rtol=1e-6, atol=1e-6)
    # and predict_action_chunk runs the projection: with a non-trivial one (two tiny
    # training steps leave it at ~1e-7) the chunk moves away from the projection-free one
    with torch.no_grad():
        policy.state_projection.weight.normal_(std=0.5, generator=torch.Generator().manual_seed(4))
        plain = lerobot_rtc.sample_chunk(policy, batch, noise=noise.clone())[..., :A]
    projected = policy.predict_action_chunk(batch, noise=noise.clone())
    assert (projected - plain).abs().max() > 1e-3
    with pytest.raises(ValueError, match="takes noise only"):
        policy.predict_action_chunk(batch, inference_delay=2)
    with pytest.raises(NotImplementedError, match="vlash train"):
        policy.forward(batch)


@pytest.mark.parametrize("trained", ["pi05"], indirect=True)
def test_lerobot_refuses_a_pi05_export_until_its_plugin_discovery_registers_it(trained):
    """A bare LeRobot process (no vlash imported): the unknown type is an error, never a
    pi0.5 run without its projection; after LeRobot's own plugin discovery (the
    lerobot_*_vlash distributions, as every LeRobot CLI runs it) the type resolves to vlash's
    policy class, and vlash_sim / vlash_scripted are LeRobot devices."""
    import subprocess
    import sys

    kind, _, _, _, exported = trained
    # one fresh process (LeRobot's start-up is slow) also checks the robot plugin's devices
    code = f"""
import sys
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class
from lerobot.robots.config import RobotConfig
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.utils.import_utils import register_third_party_plugins
print("vlash-imported:", any(m == "vlash" or m.startswith("vlash.") for m in sys.modules))
print("sim-known:", "vlash_sim" in RobotConfig.get_known_choices())
try:
    PreTrainedConfig.from_pretrained({str(exported)!r})
    print("loaded-without-plugin")
except Exception as e:
    print("refused:", "vlash_pi05" in str(e))
register_third_party_plugins()
print("sim-known:", "vlash_sim" in RobotConfig.get_known_choices(),
      "vlash_scripted" in TeleoperatorConfig.get_known_choices())
config = PreTrainedConfig.from_pretrained({str(exported)!r})
print(get_policy_class(config.type).__name__)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=110)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split()[-10:] == [
        "vlash-imported:", "False", "sim-known:", "False", "refused:", "True",
        "sim-known:", "True", "True", "VlashPi05Policy",
    ]  # fmt: skip


@pytest.mark.parametrize("trained", ["pi05"], indirect=True)
def test_a_pi05_export_is_refused_where_a_plain_pi05_is_expected(trained):
    """LeRobot's pi0.5 loader would return random weights for it (strict load, caught):
    vlash's loading of a LeRobot dir checks the saved type first."""
    kind, _, _, _, exported = trained
    with pytest.raises(ValueError, match="holds a 'vlash_pi05' policy, not 'pi05'"):
        la.load_policy("pi05", str(exported))


@pytest.mark.parametrize("trained", ["pi05"], indirect=True)
def test_lerobot_eval_runs_a_pi05_export_to_vlash_s_actions(trained, tmp_path, monkeypatch):
    """LeRobot's own `lerobot-eval` (its console entry point, in this process so the tiny
    gemma applies) on PushT with a vlash pi0.5 export whose state projection is far from
    zero: it builds `VlashPi05Policy`, and every chunk it computes, after LeRobot's
    postprocessor, is the chunk `vlash.policies.pretrained.load` deploys for the same
    observation and noise (and not the projection-free one)."""
    import json
    import shutil
    import sys

    import gym_pusht  # noqa: F401 (LeRobot's PushT: the dev extra installs it)
    from lerobot.scripts import lerobot_eval
    from safetensors.torch import load_file, save_file

    from vlash.policies.vlash_pi05.modeling_vlash_pi05 import PROJECTION_KEY, VlashPi05Policy

    kind, _, _, _, exported = trained
    export = tmp_path / "export"
    shutil.copytree(exported, export)
    weights = load_file(export / "model.safetensors")
    gen = torch.Generator().manual_seed(4)
    for key in (f"{PROJECTION_KEY}.weight", f"{PROJECTION_KEY}.bias"):
        weights[key] = torch.randn(weights[key].shape, generator=gen) * 0.5
    save_file(weights, export / "model.safetensors", metadata={"format": "pt"})

    inputs: list[dict] = []  # what lerobot-eval hands its policy preprocessor, per step
    chunks: list[tuple[torch.Tensor, torch.Tensor, int]] = []  # (noise, chunk, step)
    made = lerobot_eval.make_pre_post_processors

    def recording_processors(*args, **kwargs):
        pre, post = made(*args, **kwargs)

        def pre_spy(obs):
            inputs.append({k: v.clone() if torch.is_tensor(v) else v for k, v in obs.items()})
            return pre(obs)

        return pre_spy, post

    predict = VlashPi05Policy.predict_action_chunk
    noise_gen = torch.Generator().manual_seed(7)

    def predict_spy(self, batch, **kw):
        b = batch["observation.state"].shape[0]
        noise = torch.randn(b, H, MAX_DIM, generator=noise_gen)
        out = predict(self, batch, noise=noise.clone())
        chunks.append((noise, out.clone(), len(inputs) - 1))
        return out

    monkeypatch.setattr(lerobot_eval, "make_pre_post_processors", recording_processors)
    monkeypatch.setattr(VlashPi05Policy, "predict_action_chunk", predict_spy)
    monkeypatch.setattr(
        sys,
        "argv",
        ["lerobot-eval", f"--policy.path={export}", "--policy.device=cpu", "--env.type=pusht",
         "--env.episode_length=6", "--eval.n_episodes=1", "--eval.batch_size=1",
         f"--output_dir={tmp_path / 'eval'}",
         '--rename_map={"observation.image": "observation.images.top"}'],
    )  # fmt: skip
    with tiny_gemma(kind):
        lerobot_eval.main()
        deployed, _ = pretrained.load(export)
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert len(chunks) >= 2  # 6 steps, H = 4: the queue refilled
    _, post = make_pre_post_processors(PreTrainedConfig.from_pretrained(str(export)), str(export))
    for noise, chunk, step in chunks:
        obs = inputs[step]
        raw = {
            features.STATE: obs["observation.state"].numpy(),
            IMAGE_KEY: obs["observation.image"],  # float [B, 3, H, W], as vlash takes it
            features.TASK: list(obs["task"]),
        }
        ours = deployed.infer(raw, noise=noise.clone())
        np.testing.assert_allclose(post(chunk).double().numpy(), ours, rtol=1e-6, atol=1e-6)
    # the projection is in those chunks: without it the first one differs
    noise, chunk, step = chunks[0]
    with torch.no_grad():
        deployed.policy.state_projection.weight.zero_()
        deployed.policy.state_projection.bias.zero_()
    obs = inputs[step]
    raw = {features.STATE: obs["observation.state"].numpy(), IMAGE_KEY: obs["observation.image"],
           features.TASK: list(obs["task"])}  # fmt: skip
    plain = deployed.infer(raw, noise=noise.clone())
    assert np.abs(post(chunk).double().numpy() - plain).max() > 1e-3
