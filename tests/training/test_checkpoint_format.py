"""The one checkpoint format: typed vlash.json (round trip, validation), the `last` symlink and
keep_last_n, exact resume of the flow mixer, and `vlash train` on a sim_expert config end to
end, then `pretrained.load` of its output dir."""

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch

from vlash import cli
from vlash.bench import delays_train
from vlash.core.action_space import ActionSpace
from vlash.policies import flow_mixer as fm
from vlash.policies import pretrained
from vlash.training import checkpoint, trainer

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "train"


def _meta(**kw) -> pretrained.PolicyMeta:
    mixed = ActionSpace(
        kinds=("delta", "absolute", "discrete"), state_dim=4, state_source=(1, 0, None, 2)
    )
    base = pretrained.PolicyMeta(
        policy_type="small_vla",
        horizon=8,
        action_space=mixed,
        trained_offsets=(0, 1, 2),
        dataset=pretrained.DatasetMeta("lerobot", "LeRobotDataset me/arm", 3, 120),
        training=pretrained.TrainingMeta(10, 4, 1e-3, 0, 0.5, 1.5),
        sim_task=None,
    )
    return replace(base, **kw)


def test_vlash_json_round_trips_a_mixed_action_space(tmp_path):
    meta = _meta()
    (tmp_path / "config.json").write_text('{"type": "small_vla"}')
    pretrained.write_meta(tmp_path, meta)
    again = pretrained.read_meta(tmp_path)
    assert again == meta
    assert again.action_space.kinds == ("delta", "absolute", "discrete")
    assert again.action_space.state_source == (1, 0, None, 2)
    assert again.action_kind == "mixed" and again.max_offset == 2
    sim = _meta(policy_type="flow_mixer", sim_task=pretrained.SimTaskMeta("goalie", "delta", 0.25))
    assert pretrained.PolicyMeta.from_dict(json.loads(json.dumps(sim.to_dict()))) == sim


def _bad(change):
    data = _meta().to_dict()
    change(data)
    return data


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(colour="red"), r"unknown field\(s\) \['colour'\]"),
        (lambda d: d.update(horizon="8"), "horizon: must be an integer"),
        (lambda d: d.update(horizon=0), "horizon: must be >= 1"),
        (lambda d: d.update(trained_offsets=[2, 1]), "trained_offsets: must be distinct"),
        (lambda d: d.pop("action_space"), "action_space: missing"),
        (lambda d: d["action_space"].update(kinds=["delta", "fast", "delta"]), "action_space"),
        (lambda d: d["action_space"].update(state_dim=3), "action_space: state_source"),
        (lambda d: d["training"].update(final_loss="low"), "training.final_loss: must be a number"),
        (lambda d: d["dataset"].update(kind="csv"), "dataset.kind: must be one of"),
        (lambda d: d.update(sim_task={"task": "goalie"}), "sim_task.action_kind: missing"),
        (lambda d: d.update(format_version=2), "format_version: 2 is not supported"),
    ],
)
def test_bad_vlash_json_is_a_value_error_naming_the_field(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        pretrained.PolicyMeta.from_dict(_bad(change))
    (tmp_path / "config.json").write_text('{"type": "small_vla"}')
    (tmp_path / "vlash.json").write_text(json.dumps(_bad(change)))
    with pytest.raises(ValueError, match="vlash.json"):
        pretrained.read_meta(tmp_path)


def test_sim_task_disturbance_defaults_to_the_tasks_own_level():
    # vlash.json written without a disturbance: the tasks' default level (1)
    assert pretrained.SimTaskMeta("goalie", "delta").disturbance == 1.0
    data = _meta(sim_task=pretrained.SimTaskMeta("goalie", "delta")).to_dict()
    data["sim_task"].pop("disturbance")
    assert pretrained.PolicyMeta.from_dict(data).sim_task.disturbance == 1.0


def _tiny(out, **kw):
    cfg = delays_train.train_config(
        "goalie", "offsets", out, episodes=16, width=16, channel_hidden=32, batch_size=32
    )
    return replace(cfg, output_dir=str(out), **{"steps": 6, "log_every": 1, **kw})


def test_last_symlink_points_at_the_newest_step_and_keep_last_n_prunes(tmp_path):
    out = tmp_path / "run"
    trainer.train(_tiny(out, steps=8, save_every=2, keep_last_n=2))
    root = out / "checkpoints"
    assert sorted(p.name for p in root.iterdir()) == ["000006", "000008", "last"]
    assert (root / "last").is_symlink() and os.readlink(root / "last") == "000008"
    assert checkpoint.last_checkpoint(out) == root / "000008"
    assert pretrained.resolve(out) == root / "last" / "pretrained_model"
    assert pretrained.resolve(root / "000006") == root / "000006" / "pretrained_model"
    for part in ("config.json", "model.safetensors", "vlash.json"):
        assert (root / "000008" / "pretrained_model" / part).is_file()
    assert (root / "000008" / "train_config.yaml").is_file()
    state = json.loads((root / "000008" / "training_state" / "training_step.json").read_text())
    assert state["step"] == 8 and state["world_size"] == 1
    keep_all = tmp_path / "all"
    trainer.train(_tiny(keep_all, steps=6, save_every=2, keep_last_n=0))
    assert [p.name for p in checkpoint.step_dirs(keep_all)] == ["000002", "000004", "000006"]


def test_flow_mixer_resume_is_exact(tmp_path):
    # extending a run (3 steps, then resumed to 6) is exact when the schedule does not
    # depend on --steps; a fitted one (the default) is refitted to the new --steps
    fixed = replace(_tiny(tmp_path).optimizer, scale_to_steps=False)
    ref = trainer.train(_tiny(tmp_path / "ref", save_every=3, optimizer=fixed))
    trainer.train(_tiny(tmp_path / "b", steps=3, save_every=3, optimizer=fixed))
    resumed = trainer.train(_tiny(tmp_path / "b", save_every=3, optimizer=fixed))
    assert resumed.start_step == 3
    logged = [json.loads(x) for x in (tmp_path / "b/metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logged] == list(range(1, 7))
    np.testing.assert_allclose([r["loss"] for r in logged], ref.losses, rtol=1e-6)
    a = safetensors.torch.load_file(
        str(tmp_path / "ref/checkpoints/last/pretrained_model/model.safetensors")
    )
    b = safetensors.torch.load_file(
        str(tmp_path / "b/checkpoints/last/pretrained_model/model.safetensors")
    )
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-6, atol=1e-7)
    ma, mb = (pretrained.read_meta(tmp_path / r) for r in ("ref", "b"))
    assert ma.training.final_loss == pytest.approx(mb.training.final_loss, rel=1e-6)


def test_vlash_train_flow_mixer_sim_expert_then_load(tmp_path, capsys):
    out = tmp_path / "fm"
    args = [
        "train", str(CONFIGS / "flow_mixer_goalie_offsets.yaml"), f"--output_dir={out}",
        "--steps=4", "--save_every=2", "--log_every=1", "--batch_size=16",
        "--dataset.sim.episodes=8", "--policy.width=16", "--policy.channel_hidden=32",
    ]  # fmt: skip
    assert cli.main(args) == 0
    assert "trained steps 0..4" in capsys.readouterr().out
    policy, meta = pretrained.load(out, task="goalie", action_kind="delta", rtc_method="bid")
    assert isinstance(policy, fm.FlowMixerPolicy) and policy.cfg.rtc_method == "bid"
    assert meta.policy_type == "flow_mixer" and meta.trained_offsets == (0, 1, 2, 3, 4)
    assert meta.sim_task == pretrained.SimTaskMeta("goalie", "delta", 0.25)
    assert meta.dataset.kind == "sim_expert" and meta.dataset.episodes == 8
    assert meta.training.steps == 4 and np.isfinite(meta.training.final_loss)
    obs = {
        "observation.state": np.zeros((3, 2)),
        "observation.environment_state": np.zeros((3, policy.cfg.env_dim)),
    }
    assert policy.infer(obs).shape == (3, 8, 2)
    with pytest.raises(ValueError, match="trained on task 'goalie', not 'catch'"):
        pretrained.load(out, task="catch")


def test_the_trainer_reads_whole_batches_like_collated_items():
    """The vectorized batch read is what default_collate of the items would give."""
    cfg = _tiny("unused")
    ds = trainer.build_dataset(cfg)
    idx = np.array([5, 0, 17, 3, 40])
    ds.set_epoch(2)
    fast = ds.batch(idx)
    slow = torch.utils.data.default_collate([ds[int(i)] for i in idx])
    assert fast.keys() == slow.keys()
    for k in fast:
        if isinstance(fast[k], torch.Tensor):
            assert fast[k].dtype == slow[k].dtype and torch.equal(fast[k], slow[k]), k
        else:
            assert list(fast[k]) == list(slow[k]), k
