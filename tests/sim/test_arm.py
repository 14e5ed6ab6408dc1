import numpy as np

from vlash.sim import arm as _arm

CFG = _arm.ArmConfig()


def test_ik_inverts_fk_inside_the_reach():
    rng = np.random.default_rng(0)
    r = rng.uniform(0.2, 0.85, 500)
    a = rng.uniform(0.0, np.pi, 500)
    target = np.stack([r * np.cos(a), r * np.sin(a)], -1)
    q = _arm.inverse_kinematics(CFG, target)
    np.testing.assert_allclose(_arm.end_effector(CFG, q), target, atol=1e-9)
    assert (np.sign(q[:, 1]) == CFG.elbow).all()


def test_fk_link_lengths():
    q = np.random.default_rng(1).uniform(-2, 2, (100, 2))
    elbow, ee = _arm.forward_kinematics(CFG, q)
    np.testing.assert_allclose(np.linalg.norm(elbow, axis=-1), CFG.link_lengths[0])
    np.testing.assert_allclose(np.linalg.norm(ee - elbow, axis=-1), CFG.link_lengths[1])


def test_step_respects_speed_and_joint_limits():
    dt = 0.05
    q = np.zeros((3, 2))
    target = np.array([[1.0, -1.0], [0.01, 0.02], [-10.0, 10.0]])
    q1 = _arm.step_joints(CFG, q, target, dt)
    max_step = CFG.max_joint_velocity * dt
    np.testing.assert_allclose(q1[0], [max_step, -max_step])
    np.testing.assert_allclose(q1[1], [0.01, 0.02])  # within the limit: reached exactly
    q = np.full((1, 2), 2.75)
    assert _arm.step_joints(CFG, q, np.full((1, 2), 9.0), dt)[0, 1] == CFG.joint_high[1]


def test_planned_path_is_reproduced_exactly_by_the_arm():
    rng = np.random.default_rng(2)
    q0 = rng.uniform(0.5, 1.5, (50, 2))
    goals = rng.uniform(-1.0, 2.0, (50, 8, 2))
    path = _arm.plan_joint_path(CFG, q0, goals, 0.05)
    q = q0
    for i in range(8):
        q = _arm.step_joints(CFG, q, path[:, i], 0.05)
        np.testing.assert_allclose(q, path[:, i], atol=1e-12)
