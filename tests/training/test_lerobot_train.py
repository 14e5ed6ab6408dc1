"""`vlash train` with a LeRobot policy: a tiny SmolVLA saved and loaded with LeRobot's own code,
LeRobot's preprocessor (tokenizer + normalizer with the dataset's statistics), packed training,
and a LeRobot-layout export."""

import json

import pytest
import torch

pytest.importorskip("transformers")
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.factory import make_pre_post_processors  # noqa: E402
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig  # noqa: E402
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy  # noqa: E402

from tests.policies.tiny_smolvlm import write_tiny_smolvlm  # noqa: E402
from vlash.policies import lerobot_adapters as la  # noqa: E402
from vlash.policies import pretrained  # noqa: E402
from vlash.training import lerobot as tl  # noqa: E402
from vlash.training import trainer  # noqa: E402
from vlash.training.config import DatasetConfig, OptimizerConfig, PolicyConfig, TrainConfig  # noqa: E402


def test_train_smolvla_from_a_lerobot_checkpoint(tmp_path):
    write_tiny_smolvlm(tmp_path / "vlm")
    torch.manual_seed(0)
    cfg = SmolVLAConfig(
        vlm_model_name=str(tmp_path / "vlm"), load_vlm_weights=False, chunk_size=4, n_action_steps=4,
        max_state_dim=8, max_action_dim=8, resize_imgs_with_padding=(32, 32), num_vlm_layers=4,
        device="cpu", tokenizer_max_length=16,
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (2,)),
                        "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, 32, 32))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
    )  # fmt: skip
    ones = {"mean": torch.zeros(2), "std": torch.ones(2)}
    pre, post = make_pre_post_processors(
        cfg, dataset_stats={"observation.state": ones, "action": ones}
    )
    for obj in (SmolVLAPolicy(cfg), pre, post):
        obj.save_pretrained(tmp_path / "policy")
    tc = TrainConfig(
        policy=PolicyConfig(type="smolvla", pretrained_path=str(tmp_path / "policy"), horizon=4, image_size=32),
        dataset=DatasetConfig(max_offset=2, synthetic_episodes=4, synthetic_length=12),
        optimizer=OptimizerConfig(lr=1e-3, warmup_steps=1),
        steps=2, batch_size=2, save_every=2, log_every=1, cpu=True, output_dir=str(tmp_path / "out"), progress=False,
    )  # fmt: skip
    ds = trainer.build_dataset(tc)
    module = tl.build_trainable(tc, ds)
    x = module.inputs(torch.utils.data.default_collate([ds[i] for i in range(2)]))
    assert x["state"].shape == (2, 3, 8) and x["actions"].shape == (2, 3, 4, 8)
    assert x["dim_mask"].tolist() == [True, True] + [False] * 6
    # the LeRobot normalizer now carries the dataset's statistics, not the checkpoint's
    stats = ds.stats()["observation.state"]
    raw = torch.utils.data.default_collate([ds[0]])["observation.state"]
    expected = (raw - torch.as_tensor(stats["mean"]).float()) / (
        torch.as_tensor(stats["std"]).float() + 1e-8
    )
    got = module.preprocessor(torch.utils.data.default_collate([ds[0]]))["observation.state"]
    torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-4)
    res = trainer.train(tc)
    assert len(res.losses) == 2 and all(torch.isfinite(torch.tensor(res.losses)))
    exported = tmp_path / "out/checkpoints/000002/pretrained_model"
    assert json.loads((exported / "config.json").read_text())["type"] == "smolvla"
    assert pretrained.read_meta(tmp_path / "out").policy_type == "smolvla"
    assert (exported / "policy_preprocessor.json").exists()
    reloaded = SmolVLAPolicy.from_pretrained(str(exported))
    trained = res.module.policy.state_dict()
    for k, v in reloaded.state_dict().items():
        torch.testing.assert_close(v, trained[k])
    # and the exported checkpoint runs behind the engine's ChunkPolicy protocol
    import numpy as np

    from vlash.core.action_space import ActionSpace
    from vlash.runtime import interfaces as base

    policy, pre, post = la.load_policy("smolvla", str(exported))
    chunk_policy = la.LeRobotChunkPolicy(policy, pre, post, ActionSpace.absolute(2))
    assert isinstance(chunk_policy, base.ChunkPolicy) and chunk_policy.horizon == 4
    obs = {
        "observation.state": np.zeros((3, 2)),
        "observation.images.top": np.zeros((3, 32, 32, 3), np.uint8),
        "task": "reach the red target",
    }
    chunk = chunk_policy.infer(obs)
    assert chunk.shape == (3, 4, 2) and np.isfinite(chunk).all()
    # pretrained.load builds the same ChunkPolicy from the output dir, with the saved action space
    loaded, meta = pretrained.load(tmp_path / "out")
    assert isinstance(loaded, la.LeRobotChunkPolicy) and loaded.horizon == 4
    assert loaded.action_space == meta.action_space == ActionSpace.absolute(2)
    assert loaded.infer(obs).shape == (3, 4, 2)


def _tiny_lerobot_dataset(root, episodes=3, length=10):
    """A LeRobotDataset v3.0 (state, action, a 32x32 camera, tasks) built offline; its stats
    are LeRobot's own (quantiles included)."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        "observation.images.top": {
            "dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"],
        },
    }  # fmt: skip
    ds = LeRobotDataset.create("local/tiny", fps=10, features=feats, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        for _ in range(length):
            ds.add_frame(
                {
                    "observation.state": rng.uniform(-1, 1, 2).astype(np.float32),
                    "action": rng.uniform(-1, 1, 2).astype(np.float32),
                    "observation.images.top": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                    "task": "reach the red target",
                }
            )
        ds.save_episode()
    ds.finalize()


def test_pi05_async_config_trains_at_tiny_size(tmp_path):
    """configs/train/pi05_async.yaml (shared observation, quantile normalization, the state
    projection) trains on its first batches, with only the sizes and paths overridden."""
    from pathlib import Path

    from tests.policies.tiny_lerobot import tiny_gemma, write_checkpoint
    from vlash.training import cli

    _tiny_lerobot_dataset(tmp_path / "data")
    ckpt = write_checkpoint("pi05", tmp_path / "base", horizon=4)
    config = Path(__file__).parents[2] / "configs/train/pi05_async.yaml"
    cfg = cli.parse(
        [
            str(config),
            "--dataset.repo_id=local/tiny",
            f"--dataset.root={tmp_path / 'data'}",
            f"--policy.pretrained_path={ckpt}",
            "--policy.horizon=4",
            "--steps=2",
            "--batch_size=2",
            "--save_every=2",
            "--cpu=true",
            "--progress=false",
            f"--output_dir={tmp_path / 'out'}",
        ]
    )
    assert cfg.dataset.shared_observation and cfg.policy.pi05_state_projection
    with tiny_gemma("pi05"):
        res = trainer.train(cfg)
        loaded, meta = pretrained.load(tmp_path / "out")
    assert len(res.losses) == 2 and all(torch.isfinite(torch.tensor(res.losses)))
    assert meta.trained_offsets == (0, 1, 2, 3) and loaded.state_projection is not None
    # every branch's offset state went through LeRobot's QUANTILES normalization (q01/q99)
    import numpy as np

    ds = trainer.build_dataset(cfg)
    batch = ds.batch(np.arange(2))
    x = res.module.inputs(batch)
    q = ds.stats()["observation.state"]
    q01, q99 = (torch.as_tensor(q[k]).float() for k in ("q01", "q99"))
    expected = 2 * (batch["observation.state"] - q01) / (q99 - q01) - 1
    assert x["state"].shape == (2, 4, 8)
    torch.testing.assert_close(x["state"][..., :2], expected, rtol=1e-5, atol=1e-5)
