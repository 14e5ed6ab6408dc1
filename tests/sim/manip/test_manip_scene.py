"""The MuJoCo manipulation suite: kinematics, stepping, headless rendering, the scripted
expert, and the gripper as a discrete dimension under quantization."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco is imported
pytest.importorskip("mujoco")

from vlash.core.quantize import quantize  # noqa: E402
from vlash.sim.manip import ik, scene  # noqa: E402
from vlash.sim.manip.expert import (  # noqa: E402
    DRIFT_PHASES,
    PHASES,
    ExpertConfig,
    ManipExpert,
    rollout,
)
from vlash.sim.manip.tasks import (  # noqa: E402
    GRIPPER,
    IMAGE_KEY,
    ManipConfig,
    make_manip_task,
    rendering_available,
)

NO_RENDER = ManipConfig(render=False)


def test_ik_matches_mujoco_forward_kinematics():
    task = make_manip_task("pick_place", 1, config=NO_RENDER)
    import mujoco

    rng = np.random.default_rng(0)
    d = task.data[0]
    for _ in range(5):
        target = np.array(
            [rng.uniform(0.14, 0.24), rng.uniform(-0.13, 0.13), rng.uniform(0.015, 0.12)]
        )
        q = ik.inverse_kinematics(target[None], rng.uniform(-0.6, 0.6))[0]
        d.qpos[task._arm_qpos] = q
        mujoco.mj_forward(task.model, d)
        np.testing.assert_allclose(d.site("tcp").xpos, target, atol=1e-6)
        np.testing.assert_allclose(ik.forward_tcp(q[None])[0], target, atol=1e-9)
        # the gripper points straight down
        np.testing.assert_allclose(d.body("hand").xmat.reshape(3, 3)[:, 0], [0, 0, -1], atol=1e-6)


def test_action_space_and_quantization_keep_the_gripper_discrete():
    task = make_manip_task("stack", 2, config=NO_RENDER)
    space = task.action_space
    assert space.kinds == ("absolute",) * 5 + ("discrete",)
    assert space.state_dim == 6
    # the closure is measured, not commanded: no action drives it, the roll-forward keeps it
    assert space.state_source == (0, 1, 2, 3, 4, None)
    from vlash.core.rollforward import ActionRollForward

    state = np.array([[0.1, 0.2, 0.3, 0.4, 0.5, 0.48]] * 2)  # fingers closed on a cube
    pending = np.zeros((2, 3, 6))
    pending[..., :5] = 0.7
    pending[..., GRIPPER] = 1.0  # the "closed" command
    rolled = ActionRollForward(space)(state, pending)
    np.testing.assert_allclose(rolled[:, :5], 0.7)
    np.testing.assert_allclose(rolled[:, GRIPPER], 0.48)
    chunk = np.zeros((2, 16, 6))
    chunk[:, :, :5] = np.linspace(0, 1, 16)[None, :, None]
    chunk[:, 7:, GRIPPER] = 1.0  # closes at action 7
    for q in (1.5, 2.0, 3.0):
        macro = quantize(chunk, q, space)
        assert set(np.unique(macro[..., GRIPPER])) <= {0.0, 1.0}  # never interpolated


def test_scene_steps_and_state_moves():
    task = make_manip_task("sort", 3, seed=2, config=NO_RENDER)
    obs = task.get_observation()
    assert obs["observation.state"].shape == (3, 6)
    assert obs["observation.environment_state"].shape == (3, 2 * 4 + 2 * 2)
    assert all("pad" in t for t in obs["task"])
    target = obs["observation.state"].copy()
    target[:, 0] += 0.1
    target[:, GRIPPER] = 0.0
    for _ in range(5):
        task.send_action(target)
    moved = task.state()[:, 0] - obs["observation.state"][:, 0]
    np.testing.assert_allclose(moved, 0.1, atol=0.01)
    # the cubes rest on the table
    np.testing.assert_allclose(task.cube_poses()[..., 2], scene.CUBE_HALF, atol=2e-3)


@pytest.mark.skipif(not rendering_available(), reason="no offscreen GL (MUJOCO_GL=egl)")
def test_renders_headless():
    task = make_manip_task("pick_place", 2, seed=0, config=ManipConfig(image_size=32))
    try:
        img = task.get_observation()[IMAGE_KEY]
        assert img.shape == (2, 32, 32, 3) and img.dtype == np.uint8
        assert img.std() > 5  # a scene, not a blank frame
        assert not np.array_equal(img[0], img[1])  # different layouts
    finally:
        task.close()


@pytest.mark.parametrize("name", ["pick_place", "stack", "sort"])
def test_expert_succeeds(name):
    task = make_manip_task(name, 3, seed=4, config=NO_RENDER)
    success, ticks, _ = rollout(task, ManipExpert(task, seed=4), seed=4)
    assert success.all()
    assert (ticks > 20).all() and (ticks < task.config.episode_steps).all()


def test_delta_variant_expert_succeeds():
    task = make_manip_task("pick_place", 2, action_kind="delta", seed=5, config=NO_RENDER)
    assert task.action_space.kinds == ("delta",) * 5 + ("discrete",)
    success, _, _ = rollout(task, ManipExpert(task, seed=5), seed=5)
    assert success.all()


def test_holding_still_fails_and_times_out():
    task = make_manip_task("pick_place", 2, config=ManipConfig(render=False, episode_steps=10))
    hold = task.state()
    hold[:, GRIPPER] = 0.0
    while not task.done().all():
        task.send_action(hold)
    assert not task.success().any()
    assert (task.completion_ticks() == 10).all()


def test_drift_disturbs_the_free_moves_only_and_the_labels_stay_clean():
    """DART-style demos: the arm is sent target + drift in the free moves, the recorded
    action is the expert's clean target, the drift is gone by the grasp, and it still works."""
    task = make_manip_task("pick_place", 4, seed=6, config=NO_RENDER)
    expert = ManipExpert(task, ExpertConfig(drift=0.15), seed=6)
    task.reset(6)
    expert.reset()
    sent, labels, phases = [], [], []
    while not task.done().all():
        action = expert.act()
        phases.append(expert.phase.copy())
        disturbed = action + expert.disturbance()
        labels.append(action)
        sent.append(disturbed)
        task.send_action(disturbed)
    assert task.success().all()
    gap = np.abs(np.array(sent) - np.array(labels))  # [T, B, 6]
    phase = np.array(phases)  # [T, B]
    free = np.isin(phase, [PHASES.index(p) for p in DRIFT_PHASES])
    assert gap[free][:, :GRIPPER].mean() > 0.03  # the free moves are disturbed
    assert (gap[..., GRIPPER] == 0).all()  # never the gripper
    closing = phase == PHASES.index("close")
    assert gap[closing].max() < 0.01  # gone before the grasp
    clean = ManipExpert(task, seed=6)
    assert (clean.disturbance() == 0).all()  # the default: no drift
