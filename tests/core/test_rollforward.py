import numpy as np
import pytest

from vlash.core.action_space import ActionSpace
from vlash.core.rollforward import ActionRollForward, FunctionRollForward, rollforward


def test_delta_actions_add_up():
    space = ActionSpace.delta(2)
    s = np.array([[1.0, -1.0]])
    pending = np.array([[[0.1, 0.2], [0.3, -0.1]]])
    np.testing.assert_allclose(rollforward(s, pending, space), [[1.4, -0.9]])


def test_absolute_actions_take_the_last_one():
    space = ActionSpace.absolute(2)
    s = np.array([[0.0, 0.0]])
    pending = np.array([[[0.5, 0.6], [0.7, 0.8]]])
    np.testing.assert_allclose(rollforward(s, pending, space), [[0.7, 0.8]])


def test_no_pending_actions_keeps_state():
    space = ActionSpace.delta(3)
    s = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(rollforward(s, np.zeros((1, 0, 3)), space), s)


def test_dim_map_joints_roll_gripper_absolute_extra_state_kept():
    # action = [dj0, dj1, gripper_cmd]; state = [j0, j1, gripper, object_x]
    space = ActionSpace(
        kinds=("delta", "delta", "discrete"), state_dim=4, state_source=(0, 1, 2, None)
    )
    s = np.array([[0.0, 1.0, 0.0, 5.0]])
    pending = np.array([[[0.1, 0.1, 1.0], [0.1, -0.3, 0.0]]])
    out = rollforward(s, pending, space)
    np.testing.assert_allclose(out, [[0.2, 0.8, 0.0, 5.0]])


def test_gripper_state_kept_when_no_action_drives_it():
    space = ActionSpace(kinds=("delta", "delta"), state_dim=3, state_source=(0, 1, None))
    s = np.array([[0.0, 0.0, 0.04]])
    out = rollforward(s, np.ones((1, 3, 2)), space)
    np.testing.assert_allclose(out, [[3.0, 3.0, 0.04]])


def test_batched_rollforward_matches_per_env():
    rng = np.random.default_rng(0)
    space = ActionSpace.delta(3)
    s, p = rng.normal(size=(5, 3)), rng.normal(size=(5, 4, 3))
    out = rollforward(s, p, space)
    for b in range(5):
        np.testing.assert_allclose(out[b], s[b] + p[b].sum(0))


def test_shape_errors_are_clear():
    space = ActionSpace.delta(2)
    with pytest.raises(ValueError, match="state has 3 dims"):
        rollforward(np.zeros((1, 3)), np.zeros((1, 1, 2)), space)
    with pytest.raises(ValueError, match="pending actions must be"):
        rollforward(np.zeros((1, 2)), np.zeros((1, 1, 3)), space)


def test_user_function_estimator_is_called_and_checked():
    calls = []

    def sim_copy(state, pending, obs):
        calls.append(obs["x"])
        return state + 2 * pending.sum(axis=-2)

    est = FunctionRollForward(sim_copy)
    out = est(np.zeros((1, 2)), np.ones((1, 2, 2)), {"x": 7})
    np.testing.assert_allclose(out, [[4.0, 4.0]])
    assert calls == [7]
    bad = FunctionRollForward(lambda s, p, o: np.full((1, 3), np.nan))
    with pytest.raises(ValueError, match="shape"):
        bad(np.zeros((1, 2)), np.ones((1, 1, 2)), {})
    nan = FunctionRollForward(lambda s, p, o: np.full((1, 2), np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        nan(np.zeros((1, 2)), np.ones((1, 1, 2)), {})
    assert np.allclose(
        ActionRollForward(ActionSpace.delta(2))(np.zeros((1, 2)), np.ones((1, 2, 2))), 2
    )


def test_action_space_validation():
    with pytest.raises(ValueError, match="unknown action kinds"):
        ActionSpace(kinds=("velocity",), state_dim=1, state_source=(0,))
    with pytest.raises(ValueError, match="state_source has"):
        ActionSpace(kinds=("delta",), state_dim=2, state_source=(0,))
    with pytest.raises(ValueError, match="outside"):
        ActionSpace(kinds=("delta",), state_dim=1, state_source=(3,))


def test_hold_action():
    d = ActionSpace.delta(2)
    np.testing.assert_array_equal(d.hold_action(np.ones((2, 2)), None), np.zeros((2, 2)))
    a = ActionSpace.absolute(2)
    np.testing.assert_array_equal(a.hold_action(np.full((1, 2), 3.0), None), [[3.0, 3.0]])
    np.testing.assert_array_equal(
        a.hold_action(np.full((1, 2), 3.0), np.array([[1.0, 2.0]])), [[1, 2]]
    )
