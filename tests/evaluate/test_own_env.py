"""The "Your own environment" path (docs/own-env.md) on the scaled-reach fixture: record demos into a
LeRobotDataset, `vlash train` the flow policy on it with a per-dim action space (delta xyz
scaled and clipped, a gripper effort, its hold value), `vlash eval` the checkpoint."""

import json
from pathlib import Path

import pytest

from tests.fixtures.scaled_reach import SPACE, ScriptedExpert, make
from vlash import cli
from vlash.evaluate import calibration
from vlash.evaluate.record import record
from vlash.policies import pretrained

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "train" / "flow_mixer_lerobot.yaml"


def test_record_train_eval(tmp_path):
    ds = record(make, ScriptedExpert(), "local/reach", root=tmp_path / "ds", episodes=4, fps=20)
    assert ds.num_episodes == 4
    # calibration reads the dataset and recovers the env's units (the flags trained with below)
    cal_json = tmp_path / "cal.json"
    calib_args = ["--repo-id=local/reach", f"--root={tmp_path / 'ds'}", "--low=-1", "--high=1"]
    assert (
        calibration.main([*calib_args, "--kinds=delta,delta,delta,effort", f"--json={cal_json}"])
        == 0
    )
    cal = json.loads(cal_json.read_text())
    assert cal["train_flags"][1] == "--dataset.action_scale=[0.01,0.01,0.01,1]"
    assert all(r["best"] == "fitted" and r["sum"] > 10 for r in cal["rows"])
    # the gripper's hold value (its command at rest) comes with the flags
    assert cal["hold"][:3] == [None] * 3 and isinstance(cal["hold"][3], float)
    assert cal["train_flags"][-1] == f"--dataset.action_hold=[nan,nan,nan,{cal['hold'][3]:.6g}]"
    # a known scale is kept (empty entries: fitted)
    known = tmp_path / "known.json"
    calibration.main([*calib_args, "--kinds=delta,delta,delta,effort", "--scale=0.02,,,",
                      f"--json={known}"])  # fmt: skip
    assert json.loads(known.read_text())["scale"][:3] == pytest.approx([0.02, 0.01, 0.01])
    out = tmp_path / "ckpt"
    args = [
        "train",
        str(CONFIG),
        "--dataset.repo_id=local/reach",
        f"--dataset.root={tmp_path / 'ds'}",
        "--dataset.action_kinds=[delta,delta,delta,effort]",
        "--dataset.action_scale=[0.01,0.01,0.01,1]",
        "--dataset.action_low=[-1,-1,-1,-1]",
        "--dataset.action_high=[1,1,1,1]",
        "--dataset.action_hold=[nan,nan,nan,-1]",
        f"--output_dir={out}",
        "--steps=4",
        "--batch_size=8",
        "--save_every=4",
        "--log_every=2",
        "--policy.width=16",
        "--policy.channel_hidden=16",
    ]
    assert cli.main(args) == 0
    meta = pretrained.read_meta(out)
    assert meta.action_space == SPACE and meta.trained_offsets == (0, 1, 2, 3, 4)
    assert meta.dataset is not None and meta.dataset.kind == "lerobot"
    ev = tmp_path / "eval"
    rc = cli.main(
        [
            "eval",
            "--env",
            "tests.fixtures.scaled_reach:make",
            "--policy",
            str(out),
            "--delays",
            "0",
            "2",
            "--n",
            "2",
            "--out",
            str(ev),
            "--env-kwargs",
            '{"max_steps": 12}',
        ]
    )
    assert rc == 0
    rows = json.loads((ev / "eval.json").read_text())["results"]
    assert {r["method"] for r in rows} == {"sync", "naive", "vlash"}
