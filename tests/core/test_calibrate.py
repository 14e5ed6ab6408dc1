"""Roll-forward calibration on the scaled-reach fixture: the fitted scale is the env's, and
the numbers point at the fitted estimator, not the raw sum."""

import numpy as np
import pytest

from tests.fixtures.scaled_reach import SCALE, SPACE, ScaledReachEnv
from vlash.core.action_space import ActionSpace
from vlash.core.calibrate import calibrate


def _episodes(n=3, steps=40):
    rng = np.random.default_rng(0)
    states, actions = [], []
    for i in range(n):
        env = ScaledReachEnv(max_steps=steps)
        obs, _ = env.reset(seed=i)
        s, a = [], []
        for _ in range(steps):
            act = rng.uniform(-1.5, 1.5, 4)  # some beyond the env's clip
            s.append(obs["agent_pos"])
            a.append(act)
            obs, *_ = env.step(act)
        states.append(np.array(s))
        actions.append(np.array(a))
    return states, actions


def test_calibration_fits_the_scale_and_prefers_it_over_the_sum():
    states, actions = _episodes()
    # what a new user declares: delta dims with clipping known, scale unknown
    guess = ActionSpace.delta(4, effort=(3,), low=-1.0, high=1.0)
    cal = calibrate(states, actions, guess, delays=(1, 4))
    np.testing.assert_allclose(cal.scale[:3], SCALE, rtol=1e-9)
    assert cal.dims == (0, 1, 2)
    for d in (1, 4):
        assert cal.best(d) == "fitted"
        assert max(cal.errors[d]["fitted"][j] for j in cal.dims) < 1e-6
        assert min(cal.errors[d]["sum"][j] for j in cal.dims) > 10  # 100x too far
    assert cal.fitted.scale[:3] == pytest.approx((SCALE,) * 3)
    rows = cal.rows()
    assert {r["estimator"] for r in rows} == {"none", "sum", "space", "fitted", "last"}
    true = calibrate(states, actions, SPACE, delays=(2,))
    assert max(true.errors[2]["space"][j] for j in true.dims) < 1e-6


def test_calibration_shape_errors_are_clear():
    with pytest.raises(ValueError, match="expected"):
        calibrate([np.zeros((5, 3))], [np.zeros((5, 4))], SPACE)


def test_a_known_scale_is_kept_and_the_effort_hold_is_the_rest_command():
    states, actions = _episodes()
    guess = ActionSpace.delta(4, effort=(3,), low=-1.0, high=1.0)
    known = calibrate(states, actions, guess, delays=(1,), known_scale=(0.5, None, None, None))
    assert known.scale[0] == 0.5  # kept, although the data says SCALE
    np.testing.assert_allclose(known.scale[1:3], SCALE, rtol=1e-9)  # the others fitted
    assert known.errors[1]["fitted"][0] > 10 * known.errors[1]["fitted"][1]  # and it shows
    expected = float(np.median([a[0, 3] for a in actions]))
    assert known.hold == (None, None, None, expected)
    with pytest.raises(ValueError, match="known_scale has 2 entries"):
        calibrate(states, actions, guess, known_scale=(1.0, 1.0))
