"""`vlash eval` on a gymnasium env it does not own (the scaled-reach fixture): the sweep's
table / JSON / plot, success from info["is_success"] or a user function, and the monitor's
verdict per point."""

import json

import numpy as np
import pytest

from tests.evaluate.helpers import tiny_flow_checkpoint
from tests.fixtures.scaled_reach import SPACE, ScriptedExpert, make
from vlash import cli
from vlash.core.action_space import ActionSpace
from vlash.evaluate import gym_eval
from vlash.policies import pretrained


def _point(space, mode, delay, **kw):
    expert = ScriptedExpert()
    expert.action_space = space
    meta = pretrained.PolicyMeta("scripted", expert.horizon, space)
    return gym_eval.evaluate_point(
        make,
        expert,
        meta,
        mode,
        delay,
        max(delay, 1),
        n=6,
        seed=0,
        max_steps=60,
        robot_kw={},
        task="reach",
        **kw,
    )


def test_scripted_expert_vlash_beats_naive_and_a_wrong_space_is_flagged():
    naive = _point(SPACE, "naive", 1)  # 0.33 (the target moves while the chunk is planned)
    vlash = _point(SPACE, "vlash", 1)  # 1.00
    assert (
        vlash["rollforward_warning"] is None and vlash["rollforward_rel_error_max"] < 1e-5
    )  # float32 actions
    assert vlash["success_rate"] > naive["success_rate"]
    wrong = _point(ActionSpace.delta(4), "vlash", 3)
    assert wrong["rollforward_warning"] and wrong["rollforward_rel_error_max"] > 10


def test_vlash_eval_cli_writes_table_json_and_plot(tmp_path, capsys):
    tiny_flow_checkpoint(tmp_path / "ckpt", SPACE, state_dim=4, env_dim=3)
    out = tmp_path / "eval"
    rc = cli.main(
        [
            "eval",
            "--env",
            "tests.fixtures.scaled_reach:make",
            "--env-kwargs",
            '{"max_steps": 20}',
            "--policy",
            str(tmp_path / "ckpt"),
            "--modes",
            "sync",
            "naive",
            "vlash",
            "--delays",
            "0",
            "2",
            "--horizons",
            "2",
            "--n",
            "3",
            "--out",
            str(out),
            "--success",
            "tests.evaluate.test_gym_eval:always",
        ]
    )
    assert rc == 0
    data = json.loads((out / "eval.json").read_text())
    rows = [r for r in data["results"] if r["task"] != "mean"]
    assert {(r["method"], r["delay"], r["horizon"]) for r in rows} == {
        ("sync", 0, 1),
        ("sync", 2, 2),
        ("sync", 1, 2),
        ("naive", 0, 1),
        ("naive", 2, 2),
        ("naive", 1, 2),
        ("vlash", 0, 1),
        ("vlash", 2, 2),
        ("vlash", 1, 2),
    }
    assert all(r["success_rate"] == 1.0 for r in rows)  # the user's success function
    assert (out / "eval.png").stat().st_size > 0 and (out / "eval.csv").is_file()
    assert "panel delay" in capsys.readouterr().out


def always(info):
    return np.ones(len(info["is_success"]), dtype=bool)


def scaled_rollforward(state, pending, observation):
    """A user roll-forward for the fixture (what `--estimator` takes)."""
    out = np.array(state, dtype=np.float64)
    out[..., :3] += 0.01 * np.clip(pending[..., :3], -1, 1).sum(axis=-2)
    if pending.shape[-2]:  # the finger width follows the last gripper effort
        out[..., 3] = 0.04 * (1.0 - np.clip(pending[..., -1, 3], -1, 1)) / 2.0
    return out


def test_user_estimator_fixes_a_unitless_space():
    fixed = _point(ActionSpace.delta(4), "vlash", 1, estimator=scaled_rollforward)
    assert fixed["rollforward_warning"] is None and fixed["rollforward_rel_error_max"] < 1e-5
    assert fixed["success_rate"] == _point(SPACE, "vlash", 1)["success_rate"]


def test_vlash_eval_runs_an_a2c2_head_as_its_own_method(tmp_path):
    import torch

    from vlash.core import features
    from vlash.policies import a2c2

    tiny_flow_checkpoint(tmp_path / "ckpt", SPACE, state_dim=4, env_dim=3)
    cfg = a2c2.A2C2Config(
        obs_keys=(features.STATE, features.ENV_STATE), obs_dim=7, action_dim=4, hidden=8
    )
    head = a2c2.A2C2Head(cfg)
    with torch.no_grad():
        head.out.bias.fill_(0.5)  # a visible, constant correction
    a2c2.save(head, a2c2.A2C2Meta(cfg, "ckpt", "vlash", 2), tmp_path / "head")
    out = tmp_path / "eval"
    argv = ["eval", "--env", "tests.fixtures.scaled_reach:make", "--env-kwargs"]
    argv += ['{"max_steps": 20}', "--policy", str(tmp_path / "ckpt"), "--modes", "naive"]
    argv += ["--delays", "1", "--n", "2", "--out", str(out), "--corrector", str(tmp_path / "head")]
    assert cli.main(argv) == 0
    rows = json.loads((out / "eval.json").read_text())["results"]
    by = {r["method"]: r for r in rows if r["task"] != "mean"}
    assert set(by) == {"naive", "vlash_a2c2"}
    assert by["vlash_a2c2"]["corrector_ms_p50"] > 0 and by["naive"]["corrector_ms_p50"] is None


def test_vlash_eval_methods_are_the_registry_s(tmp_path, capsys):
    """Method names are vlash.runtime.methods' (the same as `vlash bench delays`); --help lists
    the valid ones; an A2C2 method without a head, or with a head of another mode, is refused."""
    from vlash.evaluate import gym_eval

    assert {"sync", "naive", "vlash", "rtc", "a2c2", "vlash_a2c2"} <= set(gym_eval.EVAL_METHODS)
    with pytest.raises(SystemExit):
        gym_eval.main(["--help"])
    assert "vlash_a2c2: mode vlash" in capsys.readouterr().out.replace("\n", " ").replace("  ", " ")
    tiny_flow_checkpoint(tmp_path / "ckpt", SPACE, state_dim=4, env_dim=3)
    base = ["--env", "tests.fixtures.scaled_reach:make", "--policy", str(tmp_path / "ckpt")]
    for methods, why in ((["bid"], "unknown method 'bid'"), (["a2c2"], "needs an A2C2 head")):
        with pytest.raises(SystemExit):
            gym_eval.main([*base, "--methods", *methods])
        assert why in capsys.readouterr().err


def test_eval_help_names_both_grammars_and_every_method(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["eval", "--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    assert "--env.type=TYPE" in text and "pusht" in text and "libero" in text
    missing = [m for m in gym_eval.EVAL_METHODS if f"{m}:" not in text]
    assert not missing, missing


def make_mute(**kw):
    """The scaled-reach env with no success signal in its infos."""
    import gymnasium as gym

    class Mute(gym.Wrapper):
        def reset(self, **kw):
            obs, _ = self.env.reset(**kw)
            return obs, {}

        def step(self, action):
            obs, reward, terminated, truncated, _ = self.env.step(action)
            return obs, reward, terminated, truncated, {}

    return Mute(make(**kw))


def test_an_env_without_a_success_signal_is_a_clear_error_not_zero_success():
    expert = ScriptedExpert()
    meta = pretrained.PolicyMeta("scripted", expert.horizon, SPACE)
    run = dict(n=2, seed=0, max_steps=10, robot_kw={}, task="mute")
    with pytest.raises(ValueError, match=r"no info\['is_success'\].*--success module:fn"):
        gym_eval.evaluate_point(make_mute, expert, meta, "naive", 1, 1, **run)
    # a success function makes it measurable
    run["robot_kw"] = {"success_fn": always_one}
    row = gym_eval.evaluate_point(make_mute, expert, meta, "naive", 1, 1, **run)
    assert row["success_rate"] == 1.0


def always_one(info):
    return True


def final_success(info):
    """A user metric: 1.0 where the step's info says success (at an episode's last step:
    whether it ended in success)."""
    return np.asarray(info["is_success"], dtype=float)


def test_a_user_metric_and_the_return_are_reported_beside_success(tmp_path, capsys):
    expert = ScriptedExpert()
    meta = pretrained.PolicyMeta("scripted", expert.horizon, SPACE)
    row = gym_eval.evaluate_point(
        make, expert, meta, "vlash", 1, 1, n=6, seed=0, max_steps=60,
        robot_kw={"metric_fn": final_success}, task="reach",
    )  # fmt: skip
    # success ends an episode, so the metric at the last step is the success itself
    assert row["metric"] == pytest.approx(row["success_rate"]) and row["success_rate"] > 0
    assert row["mean_return"] < 0  # the env's reward is minus the distance
    tiny_flow_checkpoint(tmp_path / "ckpt", SPACE, state_dim=4, env_dim=3)
    out = tmp_path / "eval"
    rc = cli.main(
        ["eval", "--env", "tests.fixtures.scaled_reach:make", "--env-kwargs", '{"max_steps": 10}',
         "--policy", str(tmp_path / "ckpt"), "--methods", "vlash", "--delays", "1",
         "--horizons", "--n", "2", "--out", str(out),
         "--metric", "tests.evaluate.test_gym_eval:final_success"]
    )  # fmt: skip
    assert rc == 0
    rows = [
        r for r in json.loads((out / "eval.json").read_text())["results"] if r["task"] != "mean"
    ]
    assert all(isinstance(r["metric"], float) for r in rows)
    assert ", metric " in capsys.readouterr().out
    assert "metric" in (out / "eval.csv").read_text().splitlines()[0]


def test_several_checkpoints_in_one_run_on_the_same_env_seeds(tmp_path, capsys):
    import shutil

    tiny_flow_checkpoint(tmp_path / "one", SPACE, state_dim=4, env_dim=3)
    shutil.copytree(tmp_path / "one", tmp_path / "two")  # the same weights, another name
    out = tmp_path / "eval"
    base = [
        "eval",
        "--env",
        "tests.fixtures.scaled_reach:make",
        "--env-kwargs",
        '{"max_steps": 20}',
    ]
    rest = ["--modes", "naive", "vlash", "--delays", "0", "1", "--n", "3", "--out", str(out)]
    policies = ["--policy", f"a={tmp_path / 'one'}", str(tmp_path / "two")]
    assert cli.main([*base, *policies, *rest]) == 0
    data = json.loads((out / "eval.json").read_text())
    rows = [r for r in data["results"] if r["task"] != "mean"]
    assert {r["method"] for r in rows} == {"naive@a", "vlash@a", "naive@two", "vlash@two"}
    assert set(data["checkpoints"]) == {"a", "two"}
    # the same weights on the same env seeds: the same outcome, point by point
    by = {(r["method"], r["delay"]): (r["success_rate"], r["mean_return"]) for r in rows}
    for m in ("naive", "vlash"):
        for d in (0, 1):
            assert by[(f"{m}@a", d)] == by[(f"{m}@two", d)]
    assert "vlash@two" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # two checkpoints with one name
        gym_eval.main(
            [*base[1:], "--policy", f"x={tmp_path / 'one'}", f"x={tmp_path / 'two'}", *rest]
        )
    assert "two checkpoints named 'x'" in capsys.readouterr().err


def test_an_action_space_override_changes_the_roll_forward_not_the_chunks(tmp_path):
    """The fixture checkpoint trained unit-less (`ActionSpace.delta(4)`, the sum of raw
    actions: 100x off): `--action-space` gives it the env's scale for this run, and the
    roll-forward monitor's error falls from over 10 to below 1e-5."""
    from vlash.policies.respaced import WithActionSpace, override

    wrong = ActionSpace.delta(4)
    fields = ("kinds", "state_source", "scale", "low", "high", "hold")
    fixed = override(wrong, {f: list(getattr(SPACE, f)) for f in fields})
    assert fixed == SPACE
    expert = ScriptedExpert()
    expert.action_space = wrong
    meta = pretrained.PolicyMeta("scripted", expert.horizon, fixed)
    r = gym_eval.evaluate_point(
        make,
        WithActionSpace(expert, fixed),
        meta,
        "vlash",
        3,
        3,
        n=6,
        seed=0,
        max_steps=60,
        robot_kw={},
        task="reach",
    )
    assert r["rollforward_warning"] is None and r["rollforward_rel_error_max"] < 1e-5
    with pytest.raises(ValueError, match="unknown field"):
        override(wrong, {"scales": [1.0]})
    with pytest.raises(ValueError, match="entries"):
        override(wrong, {"scale": [1.0]})


def test_the_action_space_flag_reaches_the_checkpoint(tmp_path, capsys):
    tiny_flow_checkpoint(tmp_path / "ckpt", ActionSpace.delta(4), state_dim=4, env_dim=3)
    out = tmp_path / "eval"
    argv = [
        "eval",
        "--env",
        "tests.fixtures.scaled_reach:make",
        "--env-kwargs",
        '{"max_steps": 20}',
        "--policy",
        str(tmp_path / "ckpt"),
        "--modes",
        "vlash",
        "--delays",
        "2",
        "--n",
        "2",
        "--out",
        str(out),
        "--action-space",
        json.dumps({"scale": list(SPACE.scale)}),
    ]
    assert cli.main(argv) == 0
    data = json.loads((out / "eval.json").read_text())
    assert data["checkpoints"]["ckpt"]["action_space"]["scale"] == list(SPACE.scale)
    with pytest.raises(SystemExit):
        gym_eval.main([*argv[1:-2], "--action-space", '{"scale": [1]}'])
    assert "entries" in capsys.readouterr().err
