"""ActionSpace units: scale, bounds, effort dims and hold values, and the roll-forward over them."""

import numpy as np
import pytest

from vlash.core.action_space import ActionSpace
from vlash.core.rollforward import rollforward


def test_default_space_is_unitless_and_rolls_exactly_as_before():
    space = ActionSpace.delta(3)
    assert not space.has_units and space.scale is None and space.hold is None
    rng = np.random.default_rng(0)
    s, p = rng.normal(size=(4, 3)), rng.normal(size=(4, 5, 3))
    np.testing.assert_array_equal(rollforward(s, p, space), s + p.sum(axis=-2))
    assert space.applied(p) is p


def test_scaled_clipped_delta_rollforward():
    # 0.01 m per action unit, actions clipped to [-1, 1]: the plain sum is 100x too far
    space = ActionSpace.delta(2, scale=0.01, low=-1.0, high=1.0)
    s = np.array([[0.5, 0.5]])
    pending = np.array([[[0.5, 3.0], [0.5, -0.2]]])
    np.testing.assert_allclose(rollforward(s, pending, space), [[0.51, 0.508]])


def test_scale_applies_to_absolute_last_command():
    space = ActionSpace.absolute(1, scale=2.0, high=1.0)
    np.testing.assert_allclose(
        rollforward(np.zeros((1, 1)), np.array([[[0.3], [5.0]]]), space), [[2.0]]
    )


def test_effort_dim_moves_no_state_and_is_kept():
    # [dx, dy, dz, gripper effort]; state [x, y, z, finger width]
    space = ActionSpace.delta(4, effort=(3,), scale=(0.01, 0.01, 0.01, 1.0), low=-1, high=1)
    assert space.kinds == ("delta", "delta", "delta", "effort")
    assert space.state_source == (0, 1, 2, None)
    s = np.array([[0.0, 0.0, 0.0, 0.04]])
    pending = np.ones((1, 3, 4))
    np.testing.assert_allclose(rollforward(s, pending, space), [[0.03, 0.03, 0.03, 0.04]])


def test_hold_values_per_dim():
    space = ActionSpace.delta(2, effort=(1,), hold=(None, -1.0))
    state = np.zeros((2, 2))
    np.testing.assert_array_equal(space.hold_action(state, None), [[0, -1], [0, -1]])
    # after a command, the effort dim repeats it (a grasp is kept), the delta dim holds 0
    np.testing.assert_array_equal(
        space.hold_action(state, np.array([[0.3, 0.7]] * 2)), [[0, 0.7]] * 2
    )
    absolute = ActionSpace.absolute(1, scale=0.5)
    np.testing.assert_allclose(absolute.hold_action(np.array([[1.0]]), None), [[2.0]])


def test_unit_errors_are_clear():
    with pytest.raises(ValueError, match="scale has 1 entries"):
        ActionSpace.delta(2, scale=(1.0,))
    with pytest.raises(ValueError, match="non-zero"):
        ActionSpace.delta(1, scale=0.0)
    with pytest.raises(ValueError, match="exceeds high"):
        ActionSpace.delta(1, low=1.0, high=-1.0)
    with pytest.raises(ValueError, match="unknown action kinds"):
        ActionSpace(kinds=("torque",), state_dim=1, state_source=(0,))  # type: ignore[arg-type]


def test_lagging_absolute_dim_approaches_its_targets():
    space = ActionSpace.absolute(2, gain=(0.5, 1.0))
    assert space.lags
    out = rollforward(np.zeros((1, 2)), np.array([[[1.0, 1.0], [1.0, 3.0]]]), space)
    np.testing.assert_allclose(out, [[0.75, 3.0]])  # 0 -> 0.5 -> 0.75; the other reaches 3
    assert not ActionSpace.absolute(1, gain=1.0).lags
    with pytest.raises(ValueError, match="gain must be in"):
        ActionSpace.absolute(1, gain=0.0)


def test_rate_limited_absolute_dim_matches_the_kinematic_arm():
    """max_step is the sim arm's speed limit per tick (and LeRobot's max_relative_target):
    the roll-forward then lands where `step_joints` puts the arm, the last target does not."""
    from vlash.sim.arm import ArmConfig, step_joints

    cfg, dt = ArmConfig(), 0.05
    m = cfg.max_joint_velocity * dt
    rng = np.random.default_rng(0)
    q0 = rng.uniform(-1, 1, (64, 2))
    targets = q0[:, None, :] + rng.uniform(-0.6, 0.6, (64, 4, 2))  # many beyond one step
    q = q0
    for k in range(4):
        q = step_joints(cfg, q, targets[:, k], dt)
    space = ActionSpace.absolute(2, max_step=m)
    assert space.lags
    np.testing.assert_allclose(rollforward(q0, targets, space), q, atol=1e-12)
    assert np.abs(rollforward(q0, targets, ActionSpace.absolute(2)) - q).max() > 0.3
    both = ActionSpace.absolute(1, gain=0.5, max_step=0.1)  # the gain first, then the clamp
    np.testing.assert_allclose(rollforward(np.zeros((1, 1)), np.ones((1, 2, 1)), both), [[0.2]])
    assert not ActionSpace.absolute(1, max_step=float("inf")).lags
    assert not ActionSpace.delta(1, max_step=0.1).lags  # a delta dim ignores it
    with pytest.raises(ValueError, match="max_step must be > 0"):
        ActionSpace.absolute(1, max_step=0.0)
