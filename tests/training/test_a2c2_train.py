"""`vlash train a2c2`: the offline samples line up with the deployment modes' chunk timing,
and the CLI trains a head on a tiny base checkpoint that lowers the held-out action error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vlash import cli
from vlash.bench.delays_train import train_one
from vlash.core import features
from vlash.core.action_space import ActionSpace
from vlash.data.offsets import Trajectory, TrajectorySource
from vlash.policies import a2c2
from vlash.training import a2c2 as a2c2_train

H = 4
CONFIG = Path(__file__).resolve().parents[2] / "configs" / "train" / "a2c2_flow_mixer.yaml"


class _IndexPolicy:
    """Chunk[i] = (state[0] + 100 i, i): the samples can be traced back to their anchor."""

    horizon = H
    action_space = ActionSpace.uniform("delta", 2)
    supports_prefix = True

    def __init__(self):
        self.prefixes: list[np.ndarray] = []

    def infer(self, obs, rtc=None):
        s = np.asarray(obs[features.STATE], dtype=np.float64)
        if rtc is not None:
            self.prefixes.append(rtc.prefix)
        i = np.arange(H)
        return np.stack([s[:, :1] + 100 * i, np.broadcast_to(i, (len(s), H))], axis=-1)


def _source() -> TrajectorySource:
    t = np.arange(20, dtype=np.float64)
    state = np.stack([t, np.zeros(20)], axis=1)  # state[0] = the frame index
    action = np.stack([np.ones(20), 1000 + t], axis=1)  # a_t[1] - 1000 = t
    env = np.stack([t * 10], axis=1)
    return TrajectorySource([Trajectory(state, action, observation={features.ENV_STATE: env})])


@pytest.mark.parametrize("mode", ["naive", "vlash", "rtc_train", "vlash_rtc_train"])
def test_samples_are_aligned_as_the_engine_executes_each_mode(mode):
    cfg = a2c2_train.A2C2TrainConfig(base_path="x", mode=mode, max_delay=2, anchors=64)
    policy = _IndexPolicy()
    s = a2c2_train.build_samples(cfg, policy, _source(), np.random.default_rng(0))
    assert len(s.index) > 64
    target_tick = s.target[:, 1] - 1000
    latest_tick = s.obs[:, 0]
    np.testing.assert_array_equal(target_tick, latest_tick)  # the newest obs is at that tick
    np.testing.assert_array_equal(s.obs[:, 2], 10 * latest_tick)  # env state read there too
    idx = s.index
    np.testing.assert_array_equal(s.chunk[np.arange(len(idx)), idx, 1], idx)
    planned = s.chunk[:, 0, 0]  # the conditioned state[0] the chunk was planned from
    np.testing.assert_array_equal(s.chunk_obs[:, 0], planned)
    anchor = s.chunk_obs[:, 2] / 10  # env state at the anchor frame c
    delay = planned - anchor  # rolled forward by d delta actions of +1 (vlash modes), else 0
    if mode in ("vlash", "vlash_rtc_train"):
        assert set(np.unique(delay)) <= {0, 1, 2} and delay.max() > 0
    else:
        np.testing.assert_array_equal(delay, 0)
    if mode == "vlash":  # index i of a chunk that took over at c + d runs at c + d + i
        np.testing.assert_array_equal(target_tick, anchor + delay + idx)
        assert idx.min() == 0
    else:  # RTC timing: index i runs at c + i, and only i >= d executes
        np.testing.assert_array_equal(target_tick, anchor + idx)
    if mode in ("rtc_train", "vlash_rtc_train"):  # the clean prefix: the demo's pending actions
        assert any(p.shape[1] > 0 for p in policy.prefixes)
        for p in policy.prefixes:
            np.testing.assert_array_equal(p[..., 0], 1.0)
    else:
        assert not policy.prefixes


def test_prefix_modes_need_a_prefix_trained_base():
    class Plain(_IndexPolicy):
        supports_prefix = False

    cfg = a2c2_train.A2C2TrainConfig(base_path="b", mode="rtc_train")
    with pytest.raises(ValueError, match="training-time RTC"):
        a2c2_train.build_samples(cfg, Plain(), _source(), np.random.default_rng(0))


def test_bad_config_values_are_refused():
    with pytest.raises(ValueError, match="valid"):
        a2c2_train.A2C2TrainConfig(mode="sync")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_delay"):
        a2c2_train.A2C2TrainConfig(max_delay=-1)


def test_cli_trains_a_head_that_lowers_the_held_out_action_error(tmp_path):
    base = train_one(
        "goalie",
        "plain",
        tmp_path,
        episodes=16,
        steps=10,
        width=16,
        channel_hidden=32,
        batch_size=32,
        log_every=0,
    )
    out = tmp_path / "head"
    rc = cli.main(
        [
            "train",
            "a2c2",
            str(CONFIG),
            f"--base_path={base}",
            "--mode=naive",
            "--max_delay=2",
            "--episodes=16",
            "--anchors=1024",
            "--steps=300",
            "--hidden=64",
            f"--output_dir={out}",
            "--progress=false",
        ]
    )
    assert rc == 0 and a2c2.is_corrector(out)
    head = a2c2.load(out)
    t = head.meta.training
    assert head.meta.mode == "naive" and head.meta.max_delay == 2 and t["steps"] == 300
    assert t["val_action_mse_corrected"] < 0.8 * t["val_action_mse_base"]
    assert head.config.obs_keys == (features.STATE, features.ENV_STATE)
    assert t["base_training"]["steps"] == 10


def test_the_shipped_a2c2_config_is_the_bench_default():
    import draccus

    cfg = draccus.parse(a2c2_train.A2C2TrainConfig, config_path=CONFIG, args=["--base_path=b"])
    want = a2c2_train.A2C2TrainConfig(base_path="b", output_dir="outputs/a2c2")
    assert cfg == want
