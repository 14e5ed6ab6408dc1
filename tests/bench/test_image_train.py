"""Image-observation checkpoints: `vlash train` on rendered sim frames, evaluated through the
engine on the rendered batched task (plumbing sizes; `vlash.bench.image_train`)."""

import numpy as np
import pytest
import torch

from vlash.bench import image_train
from vlash.core import features
from vlash.policies import pretrained
from vlash.sim import tasks
from vlash.sim.evaluate import run_engine
from vlash.sim.tasks.base import IMAGE_KEY
from vlash.training import trainer

TINY = dict(episodes=4, steps=3, width=16, depth=1, log_every=0)


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    root = tmp_path_factory.mktemp("image_ckpt")
    return {v: image_train.train_one("goalie", v, root, **TINY) for v in ("plain", "offsets")}


def test_image_dataset_has_frames_and_no_world_vector_input():
    cfg = image_train.train_config("goalie", "offsets", "unused", **TINY)
    assert cfg.dataset.sim.observation == "image"
    assert cfg.dataset.shared_observation and cfg.dataset.max_offset == 4
    ds = trainer.build_dataset(cfg)
    b = ds.batch(np.arange(3))
    assert b[IMAGE_KEY].shape == (3, 32, 32, 3) and b[IMAGE_KEY].dtype == torch.uint8
    assert b[features.STATE].shape == (3, 5, 2)  # one state per offset branch
    assert b[features.ACTION].shape == (3, 5, 8, 2)


def test_train_image_checkpoints_and_run_them_on_the_rendered_task(ckpts):
    for variant, path in ckpts.items():
        policy, meta = pretrained.load(path, task="goalie", action_kind="delta")
        assert meta.sim_task is not None and meta.sim_task.observation == "image"
        assert meta.trained_offsets == tuple(range(image_train.VARIANTS[variant] + 1))
        assert policy.model.config.num_cameras == 1 and policy.model.config.image_size == 32
        assert image_train._cached(path, image_train.train_config("goalie", variant).dataset.sim)
    policy, meta = pretrained.load(ckpts["offsets"], num_steps=2)
    task = tasks.make_task(
        "goalie", 4, disturbance=0.25, config=image_train.image_task_config("goalie")
    )
    obs = task.get_observation()
    assert obs[IMAGE_KEY].shape == (4, 32, 32, 3) and obs[IMAGE_KEY].dtype == np.uint8
    policy.generator.manual_seed(1)
    success, tl = run_engine(
        task,
        policy,
        mode="vlash",
        delay=2,
        execution_horizon=2,
        seed=3,
        trained_offsets=meta.trained_offsets,
    )
    assert success.shape == (4,) and success.dtype == bool
    assert np.array_equal(success, task.success())
    assert len(tl.inferences) >= len(tl.ticks) // 2 - 1  # one request every K = 2 ticks


def test_cached_checkpoint_of_other_demos_is_refused(ckpts):
    with pytest.raises(ValueError, match="other demo settings|not"):
        image_train.train_one("goalie", "plain", ckpts["plain"].parents[1], disturbance=1.0, **TINY)


@pytest.mark.parametrize("variant", ["plain", "offsets"])
@pytest.mark.parametrize("task", sorted(tasks.TASKS))
def test_shipped_small_vla_image_configs_match_the_bench_configs(task, variant):
    from pathlib import Path

    from vlash.training import cli

    configs = Path(__file__).resolve().parents[2] / "configs" / "train"
    cfg = cli.parse([str(configs / f"small_vla_sim_{task}_{variant}.yaml")])
    assert cfg == image_train.train_config(task, variant)
    assert cfg.policy.type == "small_vla" and cfg.dataset.sim.observation == "image"
    assert cfg.dataset.max_offset == image_train.VARIANTS[variant]


def test_command_line_variants_are_the_trained_ones(capsys):
    """The CLI's choices are VARIANTS; another name exits 2 before anything trains."""
    from typing import get_args

    assert get_args(image_train.Variant) == tuple(image_train.VARIANTS)
    with pytest.raises(SystemExit) as e:
        image_train.main(["--tasks", "goalie", "--variants", "rtc_train"])
    assert e.value.code == 2 and "rtc_train" in capsys.readouterr().err
