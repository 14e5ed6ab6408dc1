"""The deploy hold (`ActionSpace.hold_action(..., at_state=True)`, sent on every exit path)
in action units: measured state over the scale for absolute dims, zero or `hold` for delta
dims, the last command or `hold` for efforts."""

import numpy as np

from vlash.core.action_space import ActionSpace


def test_unit_less_absolute_holds_the_measured_state():
    out = ActionSpace.absolute(2).hold_action(
        np.array([[0.3, -0.2]]), np.array([[1.0, 1.0]]), at_state=True
    )
    np.testing.assert_array_equal(out, [[0.3, -0.2]])


def test_units_scale_and_hold_values_are_respected():
    space = ActionSpace.absolute(3, effort=(2,), scale=(0.5, 2.0, 1.0), hold=(None, None, -1.0))
    state = np.array([[0.3, 0.4, 7.0]])
    first = space.hold_action(
        state, None, at_state=True
    )  # before any command: the gripper's neutral value
    np.testing.assert_allclose(first, [[0.6, 0.2, -1.0]])
    later = space.hold_action(
        state, np.array([[9.0, 9.0, 0.25]]), at_state=True
    )  # the last effort kept
    np.testing.assert_allclose(later, [[0.6, 0.2, 0.25]])


def test_delta_dims_hold_zero_or_their_hold_value():
    space = ActionSpace.delta(2, hold=(None, 0.1))
    out = space.hold_action(np.zeros((1, 2)), np.array([[0.5, 0.5]]), at_state=True)
    np.testing.assert_allclose(out, [[0.0, 0.1]])
