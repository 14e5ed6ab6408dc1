import json

import numpy as np
import pytest

from vlash.core import features
from vlash.sim import arm as _arm
from vlash.sim import demos
from vlash.sim.tasks import make_task

lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")


@pytest.mark.parametrize("images", [False, True])
def test_demos_round_trip_through_lerobot(tmp_path, images):
    root = tmp_path / "ds"
    cfg = demos.DemoDatasetConfig(
        task="reach_jump",
        action_kind="delta",
        num_episodes=3,
        num_envs=4,
        images=images,
        image_size=16,
    )
    demos.write_demos("vlash/test_reach", root, cfg)
    ds = lerobot_dataset.LeRobotDataset("vlash/test_reach", root=root)
    assert ds.num_episodes == 3 and ds.fps == 20
    assert ds.meta.features[features.ENV_STATE]["shape"] == (4,)
    item = ds[0]
    assert item[features.STATE].shape == (2,) and item[features.ACTION].shape == (2,)
    assert item[features.TASK] == "reach the target"
    if images:
        assert item["observation.images.top"].shape == (3, 16, 16)
    # Replaying the recorded delta actions from the recorded first state reproduces the
    # recorded states: the dataset is self-consistent (and roll-forward is exact).
    ep0 = ds.meta.episodes[0]
    rows = [ds[i] for i in range(ep0["dataset_from_index"], ep0["dataset_to_index"])]
    states = np.stack([r[features.STATE].numpy() for r in rows])
    actions = np.stack([r[features.ACTION].numpy() for r in rows])
    arm = make_task("reach_jump", 1).config.arm
    q = states[:1].astype(np.float64)
    for t in range(len(rows) - 1):
        q = _arm.step_joints(arm, q, q + actions[t : t + 1], 0.05)
        np.testing.assert_allclose(q[0], states[t + 1], atol=1e-4)
    meta = json.loads((root / "vlash_sim.json").read_text())
    assert meta["demo_config"]["task"] == "reach_jump" and meta["expert_success_rate"] > 0.9
