"""vlash on a gymnasium env it does not own, installed from the registry: LeRobot's PushT
(`pip install 'vlash[envs]'`, i.e. gym-pusht). Skipped when the extra is absent.

PushT: absolute agent targets in [0, 512]^2 (a PD controller follows them), state agent_pos,
world environment_state (16 keypoints), info["is_success"], 300 steps."""

import json

import numpy as np
import pytest

gym_pusht = pytest.importorskip("gym_pusht")

import gymnasium as gym  # noqa: E402

from tests.evaluate.helpers import tiny_flow_checkpoint  # noqa: E402
from vlash import cli  # noqa: E402
from vlash.core import features  # noqa: E402
from vlash.core.action_space import ActionSpace  # noqa: E402
from vlash.core.calibrate import calibrate  # noqa: E402
from vlash.runtime.adapters import GymRobot  # noqa: E402

ENV = "gym_pusht/PushT-v0"
SPACE = ActionSpace.absolute(2, low=0.0, high=512.0)


def test_pusht_keys_map_to_lerobot_features():
    env = gym.make(ENV, obs_type="environment_state_agent_pos")
    robot = GymRobot(env, SPACE)
    robot.reset(seed=0)
    obs = robot.get_observation()
    assert obs[features.STATE].shape == (1, 2) and obs[features.ENV_STATE].shape == (1, 16)
    robot.send_action(obs[features.STATE])
    assert robot.success().shape == (1,)
    pixels = GymRobot(gym.make(ENV, obs_type="pixels_agent_pos"), SPACE)
    pixels.reset(seed=0)
    img = pixels.get_observation()["observation.images.pixels"]
    assert img.dtype == np.uint8 and img.shape[0] == 1 and img.shape[-1] == 3


def test_pusht_calibration_fits_the_controllers_lag():
    env = gym.make(ENV, obs_type="environment_state_agent_pos")
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    states, actions, target = [], [], obs["agent_pos"]
    for t in range(120):
        if t % 10 == 0:
            target = rng.uniform(100, 400, 2)
        states.append(obs["agent_pos"])
        actions.append(target)
        obs, *_ = env.step(target.astype(np.float32))
    cal = calibrate([np.array(states)], [np.array(actions)], SPACE, delays=(1, 4))
    errs = {d: {k: float(np.mean(v)) for k, v in cal.errors[d].items()} for d in (1, 4)}
    assert errs[4]["space"] < errs[4]["none"]  # at Δ=4 the target is the better guess ...
    assert errs[1]["space"] > errs[1]["none"]  # ... at Δ=1 worse than none: the PD lags
    assert all(0.2 < g < 0.6 for g in cal.gain)  # the fitted lag (0.37 per step)
    assert cal.best(1) == cal.best(4) == "fitted"
    assert errs[1]["fitted"] < 0.5 * errs[1]["none"]
    assert errs[4]["sum"] > errs[4]["space"]  # summing absolute targets is wrong


def test_vlash_eval_on_pusht(tmp_path):
    tiny_flow_checkpoint(tmp_path / "ckpt", SPACE, state_dim=2, env_dim=16)
    out = tmp_path / "eval"
    rc = cli.main(
        [
            "eval",
            "--env",
            ENV,
            "--import",
            "gym_pusht",
            "--env-kwargs",
            '{"obs_type": "environment_state_agent_pos"}',
            "--policy",
            str(tmp_path / "ckpt"),
            "--modes",
            "naive",
            "vlash",
            "--delays",
            "2",
            "--n",
            "2",
            "--max-steps",
            "16",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    rows = [r for r in json.loads((out / "eval.json").read_text())["results"] if r["task"] == ENV]
    assert {r["method"] for r in rows} == {"naive", "vlash"}
    vlash = next(r for r in rows if r["method"] == "vlash")
    assert vlash["rollforward_rel_error_max"] is not None  # the monitor checked PushT's chunks
