import dataclasses

import numpy as np
import pytest

from vlash.core import features
from vlash.runtime.interfaces import ChunkPolicy, Episodic, Eventful, Robot
from vlash.sim.evaluate import run_engine, success_rate
from vlash.sim.tasks import TASKS, make_expert, make_task

NAMES = sorted(TASKS)
N = 300


def test_registry_lists_valid_names_on_error():
    with pytest.raises(ValueError, match="valid tasks") as err:
        make_task("nope", 4)
    for name in NAMES:
        assert name in str(err.value)
    with pytest.raises(ValueError, match="action_kind"):
        make_task("goalie", 4, action_kind="velocity")
    assert len(NAMES) >= 5


@pytest.mark.parametrize("name", NAMES)
def test_protocols_and_observation_layout(name):
    cfg = dataclasses.replace(TASKS[name][0].config_cls(), render=True, image_size=32)
    task = make_task(name, 6, action_kind="absolute", config=cfg)
    expert = make_expert(task, horizon=5)
    assert isinstance(task, Robot) and isinstance(task, Episodic) and isinstance(task, Eventful)
    assert isinstance(expert, ChunkPolicy) and expert.horizon == 5
    assert task.action_space.is_absolute and expert.action_space == task.action_space
    obs = task.get_observation()
    assert obs[features.STATE].shape == (6, 2)
    assert obs[features.ENV_STATE].shape == (6, task.env_state_dim)
    assert obs[features.TASK] == [task.instruction] * 6
    image = obs["observation.images.top"]
    assert image.shape == (6, 32, 32, 3) and image.dtype == np.uint8
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 2  # the scene is drawn
    chunk = expert.infer(obs)
    assert chunk.shape == (6, 5, 2) and np.isfinite(chunk).all()


@pytest.mark.parametrize("kind", ["delta", "absolute"])
@pytest.mark.parametrize("name", NAMES)
def test_expert_succeeds_at_zero_delay(name, kind):
    task = make_task(name, N, action_kind=kind, seed=11)
    success, timeline = run_engine(task, make_expert(task), mode="sync", execution_horizon=1)
    assert task.done().all() and sum(timeline.stall_ticks().values()) == 0
    assert success.mean() >= 0.95, f"{name}/{kind}: {success.mean():.3f}"


@pytest.mark.parametrize("name", NAMES)
def test_delta_and_absolute_chunks_drive_the_same_motion(name):
    """The arm executes a planned chunk exactly, so both action kinds replay one plan."""
    runs = []
    for kind in ("delta", "absolute"):
        task = make_task(name, 20, action_kind=kind, seed=5, disturbance=0.0)
        chunk = make_expert(task).infer(task.get_observation())
        qs = []
        for i in range(chunk.shape[1]):
            task.send_action(chunk[:, i])
            qs.append(task.get_observation()[features.STATE])
        runs.append(np.stack(qs, 1))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-9)


def _mean_success(kind, mode="sync", delay=0, execution_horizon=1):
    """Expert success under the engine; in vlash mode the expert predicts the world `delay`
    ticks past the (old) observation (lead), the robot state is the engine's roll-forward."""
    out = {}
    for name in NAMES:
        task = make_task(name, 200, action_kind=kind, seed=3)
        expert = make_expert(task, lead=delay if mode == "vlash" else 0)
        out[name] = success_rate(
            task, expert, mode=mode, delay=delay, execution_horizon=execution_horizon
        )
    return out


def test_observation_delay_matters():
    """The benchmark protocol (delay 4, execution horizon K = 4): naive async (delta actions, engine naive mode)
    drops every task by >= 30 points; even with the current robot state and the world
    predicted forward (engine vlash mode + expert lead: the best VLASH can do) the old world costs >= 5 points."""
    d0 = _mean_success("delta")
    naive = _mean_success("delta", "naive", delay=4, execution_horizon=4)
    aligned = _mean_success("delta", "vlash", delay=4, execution_horizon=4)
    for name in NAMES:
        assert naive[name] <= d0[name] - 0.3, (name, d0[name], naive[name])
        assert aligned[name] <= d0[name] - 0.05, (name, d0[name], aligned[name])
        assert aligned[name] >= naive[name] + 0.1, (name, naive[name], aligned[name])


def test_straight_puck_is_blocked_on_an_old_observation_but_kicks_break_it():
    """The issue's criterion: delay alone is harmless on a predictable path."""
    rates = []
    for disturbance in (0.0, 1.0):
        task = make_task("goalie", N, action_kind="absolute", seed=2, disturbance=disturbance)
        rates.append(
            success_rate(task, make_expert(task), mode="naive", delay=4, execution_horizon=4)
        )
    assert rates[0] >= 0.95 and rates[1] <= rates[0] - 0.1, rates


def test_finished_envs_freeze():
    task = make_task("catch", 50, seed=0)
    expert = make_expert(task)
    while not task.done().any():
        task.send_action(expert.infer(task.get_observation())[:, 0])
    done = task.done()
    before = task.get_observation()
    success = task.success()
    task.send_action(np.full((50, 2), 0.1))
    after = task.get_observation()
    for key in (features.STATE, features.ENV_STATE):
        np.testing.assert_array_equal(after[key][done], before[key][done])
    np.testing.assert_array_equal(task.success()[done], success[done])


@pytest.mark.parametrize("name", NAMES)
def test_inject_event_changes_the_world(name):
    task = make_task(name, 64, seed=1, disturbance=0.0)
    if name == "whack_a_mole":
        before = task.get_observation()[features.ENV_STATE][:, 0].copy()
        task.inject_event()
        after = task.get_observation()[features.ENV_STATE][:, 0]
        assert (before == 0).all() and (after == 1).all()  # a mole popped up everywhere
        return
    before = task.get_observation()[features.ENV_STATE]
    task.inject_event()
    after = task.get_observation()[features.ENV_STATE]
    assert (np.abs(after - before).max(axis=1) > 1e-6).mean() > 0.9


def test_ball_flies_a_parabola_without_gusts():
    task = make_task("catch", 8, seed=4, disturbance=0.0)
    p0, v0 = task.ball.copy(), task.vel.copy()
    hold = task.action_space.hold_action(task.q, None)
    for _ in range(5):
        task.send_action(hold)
    t = 5 * task.config.dt
    alive = ~task.done()
    expected = p0 + v0 * t + 0.5 * np.array([0.0, -task.config.gravity]) * t**2
    np.testing.assert_allclose(task.ball[alive], expected[alive], atol=1e-9)


def test_puck_stays_between_the_walls():
    task = make_task("goalie", 500, seed=0, disturbance=3.0)
    lim = task.config.wall_x - task.config.puck_radius
    for _ in range(task.config.episode_steps):
        task.send_action(np.zeros((500, 2)))
        assert (np.abs(task.puck[:, 0]) <= lim + 1e-9).all()


def test_pole_falls_at_the_unstable_rate_when_the_arm_holds_still():
    cfg = dataclasses.replace(TASKS["balance"][0].config_cls(), substeps=50)
    task = make_task("balance", 4, seed=0, disturbance=0.0, config=cfg)
    task.theta[:] = 1e-3
    task.omega[:] = 0.0
    for _ in range(4):
        task.send_action(np.zeros((4, 2)))
    k = np.sqrt(cfg.gravity / cfg.pole_length)
    expected = 1e-3 * np.cosh(k * 4 * cfg.dt)  # linear, undamped solution
    np.testing.assert_allclose(task.theta, expected, rtol=0.05)


def test_disturbances_do_not_depend_on_the_policy():
    """Same seed, different policies: the same kicks hit the same pucks at the same ticks."""
    a = make_task("goalie", 200, seed=9)
    b = make_task("goalie", 200, seed=9)
    expert = make_expert(a)
    for _ in range(15):
        a.send_action(expert.infer(a.get_observation())[:, 0])
        b.send_action(np.zeros((200, 2)))
        both = ~a.done() & ~b.done()
        np.testing.assert_array_equal(a.puck[both], b.puck[both])
    assert both.sum() > 100


@pytest.mark.parametrize("name", sorted(TASKS))
def test_snapshot_of_a_running_task_renders_the_same_frame_elsewhere(name):
    cfg = dataclasses.replace(make_task(name, 1).config, render=True, image_size=32)
    task = make_task(name, 5, config=cfg, seed=3)
    expert = make_expert(task)
    for _ in range(7):
        task.send_action(expert.infer(task.get_observation())[:, 0])
    viewer = make_task(name, 2, config=cfg, seed=99, disturbance=0.0)
    viewer.load_snapshot(task.snapshot(2))
    np.testing.assert_array_equal(viewer.render(), task.render()[:2])
    np.testing.assert_array_equal(viewer.get_observation()[features.STATE], task.q[:2])
    with pytest.raises(ValueError, match="shape"):
        viewer.load_snapshot(task.snapshot(3))
