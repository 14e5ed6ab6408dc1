"""Expert demonstrations written as a LeRobotDataset v3.0 with video, read back by LeRobot,
and a few `vlash train` steps on them (small VLA; LeRobot's SmolVLA through the shipped
configs), the trained checkpoints then driving the sim through the engine."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco is imported
pytest.importorskip("mujoco")

from vlash.sim.manip.tasks import ManipConfig, rendering_available  # noqa: E402

pytestmark = pytest.mark.skipif(not rendering_available(), reason="no offscreen GL (EGL)")

SMALL = ManipConfig(image_size=32)


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    from vlash.sim.manip.dataset import record

    root = tmp_path_factory.mktemp("manip") / "dataset"
    stats = record(root, episodes_per_task=1, batch=1, seed=3, config=SMALL)
    assert stats.kept == {"pick_place": 1, "stack": 1, "sort": 1}
    return root, stats


def test_dataset_round_trips_through_lerobot(dataset_root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, stats = dataset_root
    ds = LeRobotDataset("vlash/manip_sim", root=root)
    assert ds.meta.info.codebase_version == "v3.0"
    assert ds.num_episodes == 3 and ds.num_frames == stats.frames
    assert ds.meta.video_keys == ["observation.images.front"]
    item = ds[0]
    assert item["observation.images.front"].shape == (3, 32, 32)
    assert item["observation.state"].shape == (6,) and item["action"].shape == (6,)
    assert item["task"] == "put the red cube on the green pad"
    # the gripper column is the expert's discrete command
    actions = ds.hf_dataset.with_format("numpy")["action"]
    assert set(np.unique(np.stack(actions)[:, 5])) == {0.0, 1.0}
    tasks = {ds[i]["task"] for i in range(0, ds.num_frames, 25)}
    assert any("stack" in t for t in tasks) and any("pad" in t for t in tasks)


def _train(root, tmp_path, policy, max_offset, shared):
    from vlash.training import trainer
    from vlash.training.config import DatasetConfig, OptimizerConfig, TrainConfig

    cfg = TrainConfig(
        dataset=DatasetConfig(
            kind="lerobot", repo_id="vlash/manip_sim", root=str(root), max_offset=max_offset,
            shared_observation=shared, state_from="action",
            action_kinds=("absolute",) * 5 + ("discrete",), state_source=(0, 1, 2, 3, 4, -1),
        ),
        policy=policy,
        optimizer=OptimizerConfig(lr=1e-3, warmup_steps=1, decay_steps=3),
        steps=3, batch_size=2, save_every=3, log_every=1, output_dir=str(tmp_path / "out"),
        progress=False, num_threads=1,
    )  # fmt: skip
    return trainer.train(cfg), tmp_path / "out"


def _drive(checkpoint, mode="vlash", delay=1, q=2.0):
    """A few engine ticks of the trained checkpoint on pick_place (batched, 2 envs)."""
    from vlash.policies import pretrained
    from vlash.runtime.clock import SimClock
    from vlash.runtime.engine import Engine, EngineConfig
    from vlash.runtime.workers import SimulatedDelayWorker
    from vlash.sim.manip.tasks import make_manip_task

    policy, meta = pretrained.load(checkpoint)
    assert meta.action_space.kinds == ("absolute",) * 5 + ("discrete",)
    task = make_manip_task("pick_place", 2, config=ManipConfig(image_size=32, episode_steps=6))
    try:
        engine = Engine(
            task,
            SimulatedDelayWorker(policy, delay),
            EngineConfig(mode=mode, execution_horizon=1, quantization=q, trained_offsets=meta.trained_offsets),
            SimClock(fps=20.0),
        )  # fmt: skip
        timeline = engine.run(7, seed=0)
    finally:
        task.close()
    assert task.done().all() and len(timeline.inferences) >= 2
    return meta


def test_vlash_train_small_vla_offsets_on_the_demos(dataset_root, tmp_path):
    from vlash.training.config import PolicyConfig

    root, _ = dataset_root
    policy = PolicyConfig(type="small_vla", horizon=8, image_size=32, max_text_len=40, width=32)
    res, out = _train(root, tmp_path, policy, max_offset=2, shared=True)
    assert len(res.losses) == 3 and np.isfinite(res.losses).all()
    meta = _drive(out)
    assert meta.trained_offsets == (0, 1, 2) and meta.dataset.kind == "lerobot"
    # the gripper's closure is driven by no action, in the checkpoint and in the samples
    assert meta.action_space.state_source == (0, 1, 2, 3, 4, None)


def test_offset_samples_keep_the_measured_gripper_closure(dataset_root):
    """state_from=action with the manip config's state_source: arm dims take the pending
    command, the gripper dim keeps its closure at the observation (the engine's roll-forward)."""
    import torch

    from vlash.data.offsets import OFFSET
    from vlash.training import trainer
    from vlash.training.config import DatasetConfig, TrainConfig

    root, _ = dataset_root
    cfg = TrainConfig(dataset=DatasetConfig(
        kind="lerobot", repo_id="vlash/manip_sim", root=str(root), max_offset=3,
        shared_observation=True, state_from="action",
        action_kinds=("absolute",) * 5 + ("discrete",), state_source=(0, 1, 2, 3, 4, -1),
    ))  # fmt: skip
    ds = trainer.build_dataset(cfg)
    src = ds.source
    t = np.arange(0, 40)
    b = ds.batch(t)
    state = b["observation.state"]
    assert b[OFFSET][0].tolist() == [0, 1, 2, 3]
    for d in range(1, 4):
        np.testing.assert_array_equal(state[:, d, 5], src.state[torch.as_tensor(t), 5])
        np.testing.assert_array_equal(state[:, d, :5], src.action[torch.as_tensor(t + d - 1), :5])
    # the command is 0/1, the closure it would have replaced is not
    assert set(np.unique(src.action[:, 5].numpy())) == {0.0, 1.0}
    assert not set(np.unique(state[:, 1:, 5].numpy())) <= {0.0, 1.0}


@pytest.mark.parametrize("variant", ["plain", "offsets"])
def test_shipped_smolvla_manip_configs_train_end_to_end(dataset_root, tmp_path, variant):
    """configs/train/smolvla_manip_{plain,offsets}.yaml through `vlash train`: LeRobot's
    SmolVLA and its real processors, built from the demos by `vlash.sim.manip.smolvla_base`
    (a tiny 32 px SmolVLM here, its vision tower pre-trained for 2 steps), a few steps, the exported LeRobot checkpoint reloaded by
    LeRobot and driving the sim."""
    pytest.importorskip("transformers")
    import json
    from pathlib import Path

    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    from vlash.cli import main
    from vlash.policies import local_smolvlm
    from vlash.sim.manip import encoder_pretrain, smolvla_base
    from vlash.training import cli

    config = Path(__file__).resolve().parents[3] / "configs/train" / f"smolvla_manip_{variant}.yaml"
    parsed = cli.parse([str(config)])
    assert parsed.policy.type == "smolvla" and parsed.policy.horizon == smolvla_base.HORIZON
    root, _ = dataset_root
    frames = encoder_pretrain.collect_frames(("pick_place",), 1, 1, 20, 32, seed=0)
    base, errors = smolvla_base.write_base(
        tmp_path / "base", root, shape=local_smolvlm.TINY, vision_frames=frames, vision_steps=2
    )
    assert set(errors) == {"pick_place"} and np.isfinite(errors["pick_place"])
    written = json.loads((base / "config.json").read_text())
    # nothing in a from-scratch SmolVLA is pre-trained: every part trains
    assert not written["freeze_vision_encoder"] and not written["train_expert_only"]
    assert written["vlm_model_name"] == str(base / "vlm")
    out = tmp_path / "out"
    rc = main(
        ["train", str(config), f"--dataset.root={root}", f"--output_dir={out}", "--steps=2",
         "--batch_size=2", "--save_every=2", f"--policy.pretrained_path={base}", "--progress=false"]
    )  # fmt: skip
    assert rc in (0, None)
    meta = _drive(out, mode="vlash" if variant == "offsets" else "rtc", delay=1, q=2.0)
    assert meta.policy_type == "smolvla"
    assert meta.trained_offsets == ((0, 1, 2, 3) if variant == "offsets" else (0,))
    exported = next(p.parent for p in out.rglob("vlash.json"))
    assert SmolVLAPolicy.from_pretrained(str(exported)).config.chunk_size == smolvla_base.HORIZON


def test_smolvla_base_refuses_a_camera_of_another_size(dataset_root, tmp_path):
    from vlash.sim.manip import smolvla_base

    root, _ = dataset_root  # 32 px demos, MANIP_SMOLVLM reads 64 px
    with pytest.raises(ValueError, match="does not match the VLM's 64 px"):
        smolvla_base.write_base(tmp_path / "base", root)


@pytest.mark.parametrize("variant", ["plain", "offsets"])
def test_shipped_manip_configs_train_end_to_end(dataset_root, tmp_path, variant):
    """configs/train/small_vla_manip_{plain,offsets}.yaml through `vlash train` (the
    keypoint encoder initialized from a pre-trained file, augmentations on), a few steps on
    the tiny demos, the checkpoint then driving the sim."""
    from pathlib import Path

    from safetensors.torch import save_file

    from vlash.cli import main
    from vlash.policies.small_vla import SmallVLAConfig
    from vlash.sim.manip import encoder_pretrain
    from vlash.training import cli

    config = (
        Path(__file__).resolve().parents[3] / "configs/train" / f"small_vla_manip_{variant}.yaml"
    )
    parsed = cli.parse([str(config)])
    assert parsed.policy.image_encoder == "keypoints" and parsed.policy.init_encoder
    sizes = SmallVLAConfig(
        image_size=parsed.policy.image_size, encoder="keypoints", keypoints=parsed.policy.keypoints,
        state_dim=6, action_dim=6,
    )  # fmt: skip
    frames = encoder_pretrain.collect_frames(("pick_place",), 1, 1, 20, sizes.image_size, seed=0)
    weights, _ = encoder_pretrain.pretrain(sizes, frames, steps=1)
    save_file(weights, str(tmp_path / "encoder.safetensors"))
    root, _ = dataset_root
    out = tmp_path / "out"
    rc = main(
        ["train", str(config), f"--dataset.root={root}", f"--output_dir={out}", "--steps=2",
         "--batch_size=2", "--save_every=2", f"--policy.init_encoder={tmp_path / 'encoder.safetensors'}",
         "--progress=false"]
    )  # fmt: skip
    assert rc in (0, None)
    meta = _drive(out, mode="vlash" if variant == "offsets" else "sync", delay=1, q=2.0)
    assert meta.trained_offsets == ((0, 1, 2, 3) if variant == "offsets" else (0,))
