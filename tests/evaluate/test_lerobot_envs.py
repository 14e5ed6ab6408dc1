"""`vlash eval --env.type=...` on LeRobot's own simulators, built with LeRobot's `make_env`
from its EnvConfig registry: tiny LeRobot policies (diffusion on PushT, ACT on ALOHA) with
their real processors, through the engine under the simulated clock. Each test asserts the
timeline (which chunk index ran at each tick) and that success is the env's is_success.

PushT needs gym-pusht (the dev extra), ALOHA gym-aloha (the envs / dev extras; rendered
headless with MUJOCO_GL=egl); each test is skipped without its env."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from tests.policies import tiny_types
from vlash import cli
from vlash.core.action_space import ActionSpace
from vlash.evaluate import lerobot_env
from vlash.policies import pretrained

S = (-1, -1)


def ticks(spec: str) -> list[tuple[int, int]]:
    """ "-- 0:2 0:3" -> [stall, (chunk 0, index 2), (chunk 0, index 3)]."""
    return [S if tok == "--" else tuple(int(x) for x in tok.split(":")) for tok in spec.split()]


def _load(path: Path) -> tuple[object, pretrained.PolicyMeta]:
    return lerobot_env.load_policy({"policy_path": str(path)})


def _pusht(n_envs: int, episode_length: int = 40):
    pytest.importorskip("gym_pusht")
    from lerobot.envs.configs import PushtEnv
    from lerobot.envs.factory import make_env

    cfg = PushtEnv(obs_type="environment_state_agent_pos", episode_length=episode_length)
    return make_env(cfg, n_envs=n_envs)


@pytest.fixture(scope="module")
def pusht_diffusion(tmp_path_factory) -> Path:
    pytest.importorskip("diffusers")  # diffusion's one extra dependency (the dev extra has it)
    root = tmp_path_factory.mktemp("pusht")
    return tiny_types.write("diffusion", root, tiny_types.features(2, 2, env_dim=16), horizon=4)


def test_pusht_diffusion_timeline_per_mode(pusht_diffusion):
    policy, meta = _load(pusht_diffusion)
    assert meta.horizon == 4 and not policy.supports_rtc  # diffusion: no exact-RTC path
    envs = _pusht(2)
    runs = {
        (mode, d): lerobot_env.evaluate_point(
            envs, policy, meta, mode, d, 2, n_episodes=2, seed=0, max_steps=8
        )
        for mode, d in (("sync", 0), ("sync", 2), ("naive", 2), ("vlash", 2))
    }
    tl = {key: r.timelines[0] for key, r in runs.items()}
    assert tl["sync", 0].executed() == ticks("0:0 0:1 1:0 1:1 2:0 2:1 3:0 3:1")
    # sync under delay: every chunk from its first action, the robot holding while it waits
    assert tl["sync", 2].executed() == ticks("-- -- 0:0 0:1 -- -- 1:0 1:1")
    assert tl["naive", 2].executed() == ticks("-- -- 0:2 0:3 1:2 1:3 2:2 2:3")
    assert tl["vlash", 2].executed() == ticks("-- -- 0:0 0:1 1:0 1:1 2:0 2:1")
    assert [r.pending for r in tl["vlash", 2].inferences][:2] == [0, 2]
    row = runs["vlash", 2].rows[0]
    assert row["task"] == "pusht" and row["n"] == 2 and row["success_rate"] == 0.0
    envs["pusht"][0].close()


def test_pusht_success_is_read_from_the_env(pusht_diffusion):
    """The T block reset onto its goal pose: PushT reports is_success at the first step and
    terminates; LeRobot's vector env autoresets in the same step, so the success is only in
    info["final_info"], which the robot reads."""
    policy, meta = _load(pusht_diffusion)
    vec = _pusht(2)["pusht"][0]
    # PushT's reset_to_state places the block body; its pose is offset by the T's centre
    on_goal = {"reset_to_state": [100.0, 100.0, 256.0 - 31.8198, 256.0 - 13.1802, np.pi / 4]}
    robot = lerobot_env.LeRobotEnvRobot(vec, meta.action_space, reset_options=on_goal)
    robot.reset(seed=0)
    robot.send_action(np.full((2, 2), 100.0))
    assert "final_info" in robot.last_info and robot.last_info["final_info"]["is_success"].all()
    assert not robot.last_info["is_success"].any()  # the reset's info
    assert robot.success().all() and robot.done().all()
    # and off the goal pose nothing succeeds
    robot = lerobot_env.LeRobotEnvRobot(vec, meta.action_space)
    robot.reset(seed=0)
    robot.send_action(np.full((2, 2), 100.0))
    assert not robot.success().any()
    vec.close()


def test_vlash_eval_cli_on_pusht_writes_table_json_and_plot(pusht_diffusion, tmp_path, capsys):
    out = tmp_path / "eval"
    rc = cli.main(
        [
            "eval",
            "--env.type=pusht",
            "--env.obs_type=environment_state_agent_pos",
            "--env.episode_length=20",
            f"--policy.path={pusht_diffusion}",
            "--modes",
            "sync",
            "vlash",
            "--delays",
            "0",
            "1",
            "--execution_horizon",
            "2",
            "--n_episodes",
            "2",
            "--batch_size",
            "2",
            "--max_steps",
            "6",
            "--out",
            str(out),
            "--json",
            str(tmp_path / "copy.json"),
        ]
    )
    assert rc == 0
    data = json.loads((tmp_path / "copy.json").read_text())
    rows = [r for r in data["results"] if r["task"] == "pusht"]
    assert {(r["method"], r["delay"], r["horizon"]) for r in rows} == {
        ("sync", 0, 2),
        ("sync", 1, 2),
        ("vlash", 0, 2),
        ("vlash", 1, 2),
    }
    assert data["config"]["env"] == {"type": "pusht", "task": "PushT-v0"}
    assert data["config"]["policy_type"] == "diffusion"
    assert (out / "eval.png").stat().st_size > 0
    assert "panel delay (K=2)" in capsys.readouterr().out


def test_libero_paper_config_parses_to_lerobots_libero_env():
    """configs/eval/libero_paper.yaml: the paper's protocol (K = 5, Δ = 0..4, the four
    suites) as LeRobot's LiberoEnv; running it needs LIBERO and the checkpoints."""
    from lerobot.envs.configs import LiberoEnv

    config = Path(__file__).parents[2] / "configs/eval/libero_paper.yaml"
    setup = lerobot_env.parse(["--config", str(config), "--policy.path=ckpt"])
    env, cfg = setup.env, setup.settings
    assert isinstance(env, LiberoEnv) and env.type == "libero"
    assert env.task.split(",") == ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
    assert cfg["execution_horizon"] == 5 and cfg["delays"] == [0, 1, 2, 3, 4]
    assert cfg["modes"] == ["sync", "vlash"] and cfg["policy_path"] == "ckpt"
    space = lerobot_env.action_space_of(cfg["action_space"], 7, 8)
    assert space.kinds[:6] == ("delta",) * 6 and space.state_source[6:] == (None, None)
    grid = lerobot_env.points(cfg["modes"], cfg["delays"], 5, [], 1, 50)
    assert grid == [("sync", d, 5) for d in range(5)] + [("vlash", d, 5) for d in range(5)]
    # the command line overrides the file, --env.* included
    setup = lerobot_env.parse(
        ["--config", str(config), "--env.task=libero_10", "--delays", "0", "3"]
    )
    assert setup.env.task == "libero_10" and setup.settings["delays"] == [0, 3]


def test_eval_refuses_what_cannot_run():
    with pytest.raises(ValueError, match="--env.type is required"):
        lerobot_env.parse(["--modes", "sync"])
    with pytest.raises(ValueError, match="unknown method .fast."):
        lerobot_env.parse(["--env.type=pusht", "--modes", "fast"])
    with pytest.raises(ValueError, match="cannot run K=4"):
        lerobot_env.points(["naive"], [2], 4, [], 1, 4)
    assert ActionSpace.absolute(2) == lerobot_env.action_space_of({}, 2, 2)


# ---- ALOHA (gym-aloha: MuJoCo + dm_control) ------------------------------------------------


@pytest.fixture(scope="module")
def aloha():
    os.environ.setdefault("MUJOCO_GL", "egl")
    pytest.importorskip("gym_aloha")
    from lerobot.envs.configs import AlohaEnv
    from lerobot.envs.factory import make_env

    from vlash.sim.manip.tasks import rendering_available

    if not rendering_available():  # the one reason to skip; any other failure is a failure
        pytest.skip("no offscreen GL (EGL): ALOHA cannot render headless here")
    cfg = AlohaEnv(task="AlohaTransferCube-v0", episode_length=20)
    envs = make_env(cfg, n_envs=1)
    envs["aloha"][0].reset(seed=0)
    yield envs
    envs["aloha"][0].close()


def test_aloha_act_vlash_and_naive_timelines(aloha, tmp_path):
    feats = tiny_types.features(14, 14, cameras={"observation.images.top": (3, 480, 640)})
    ckpt = tiny_types.write("act", tmp_path, feats, horizon=4)
    policy, meta = _load(ckpt)
    assert meta.policy_type == "act" and meta.horizon == 4
    vlash = lerobot_env.evaluate_point(
        aloha, policy, meta, "vlash", 1, 2, n_episodes=1, seed=0, max_steps=5
    )
    naive = lerobot_env.evaluate_point(
        aloha, policy, meta, "naive", 1, 2, n_episodes=1, seed=0, max_steps=3
    )
    assert vlash.timelines[0].executed() == ticks("-- 0:0 0:1 1:0 1:1")
    assert naive.timelines[0].executed() == ticks("-- 0:1 0:2")
    first = vlash.timelines[0].inferences[1]
    assert first.pending == 1  # the roll-forward over the action executed during Δ = 1
    row = vlash.rows[0]
    assert row["task"] == "aloha" and row["n"] == 1 and row["success_rate"] == 0.0
