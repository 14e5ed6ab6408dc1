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
