import numpy as np
import pytest

from vlash.core.action_space import ActionSpace
from vlash.core.quantize import dequantize, num_macro_actions, quantize


def test_integer_q_delta_sums_groups():
    chunk = np.arange(12, dtype=float).reshape(1, 6, 2)
    out = quantize(chunk, 3, ActionSpace.delta(2))
    np.testing.assert_allclose(out, [[chunk[0, :3].sum(0), chunk[0, 3:].sum(0)]])


def test_integer_q_absolute_takes_group_endpoint():
    chunk = np.arange(12, dtype=float).reshape(1, 6, 2)
    out = quantize(chunk, 2, ActionSpace.absolute(2))
    np.testing.assert_allclose(out[0], chunk[0, [1, 3, 5]])


def test_partial_last_group():
    chunk = np.ones((1, 7, 1))
    assert num_macro_actions(7, 3) == 3
    np.testing.assert_allclose(quantize(chunk, 3, ActionSpace.delta(1))[0, :, 0], [3, 3, 1])


def test_q_one_is_identity():
    chunk = np.random.default_rng(0).normal(size=(2, 5, 3))
    np.testing.assert_array_equal(quantize(chunk, 1, ActionSpace.delta(3)), chunk)


@pytest.mark.parametrize("q", [1.5, 2.0, 2.5, 3.0, 1.25, 7.9])
def test_delta_end_state_preserved(q):
    rng = np.random.default_rng(1)
    chunk = rng.normal(size=(4, 16, 3))
    out = quantize(chunk, q, ActionSpace.delta(3))
    assert out.shape[1] == num_macro_actions(16, q)
    np.testing.assert_allclose(out.sum(axis=1), chunk.sum(axis=1), atol=1e-12)


def test_fractional_q_delta_interpolates_cumulative_path():
    # constant velocity 1: macro-actions of q=1.5 each move 1.5 except the last partial one
    chunk = np.ones((1, 4, 1))
    out = quantize(chunk, 1.5, ActionSpace.delta(1))[0, :, 0]
    np.testing.assert_allclose(out, [1.5, 1.5, 1.0])


def test_fractional_q_absolute_interpolates_positions():
    # positions after each action: 1, 2, 3, 4 -> sampled at tau = 1.5, 3, 4
    chunk = np.arange(1, 5, dtype=float).reshape(1, 4, 1)
    out = quantize(chunk, 1.5, ActionSpace.absolute(1))[0, :, 0]
    np.testing.assert_allclose(out, [1.5, 3.0, 4.0])


def test_gripper_dim_is_never_summed_nor_interpolated():
    space = ActionSpace.delta(2, discrete=(1,))
    chunk = np.array([[[0.1, -1.0], [0.1, -1.0], [0.1, 1.0], [0.1, 1.0]]])
    out = quantize(chunk, 2, space)
    np.testing.assert_allclose(out[0, :, 0], [0.2, 0.2])
    np.testing.assert_allclose(out[0, :, 1], [-1.0, 1.0])
    frac = quantize(chunk, 1.5, space)
    assert set(np.unique(frac[0, :, 1])) <= {-1.0, 1.0}


def test_bad_q_and_shapes():
    with pytest.raises(ValueError, match=">= 1"):
        quantize(np.zeros((1, 4, 1)), 0.5, ActionSpace.delta(1))
    with pytest.raises(ValueError, match=">= 1"):
        quantize(np.zeros((1, 4, 1)), float("nan"), ActionSpace.delta(1))
    with pytest.raises(ValueError, match="chunk must be"):
        quantize(np.zeros((1, 4, 2)), 2, ActionSpace.delta(1))


def test_bounded_delta_actions_are_clipped_before_summing():
    space = ActionSpace.delta(1, low=-1.0, high=1.0)
    small = np.array([[[0.2], [0.3], [5.0], [-0.4]]])  # 5.0 is applied as 1.0 by the env
    np.testing.assert_allclose(quantize(small, 2.0, space)[0, :, 0], [0.5, 0.6])
    # an unbounded space sums the raw actions, as before
    np.testing.assert_allclose(quantize(small, 2.0, ActionSpace.delta(1))[0, :, 0], [0.5, 4.6])


def test_a_macro_action_beyond_the_bounds_is_refused():
    space = ActionSpace.delta(2, low=-1.0, high=1.0)
    chunk = np.zeros((1, 4, 2))
    chunk[0, :2, 1] = 0.8  # dim 1: 0.8 + 0.8 = 1.6 in one tick, beyond high = 1
    with pytest.raises(ValueError, match=r"q=2 .* delta dim 1 reach 1\.6.*high=1"):
        quantize(chunk, 2.0, space)
    np.testing.assert_array_equal(quantize(chunk, 1.0, space), chunk)  # q=1: unchanged


@pytest.mark.parametrize("q", [1.0, 2.0, 3.0, 4.0])
def test_dequantize_inverts_quantize_for_integer_q(q):
    """Requantizing the dequantized chunk gives the same macro-actions (delta, absolute and
    a discrete dim), so RTC's frozen prefix in policy steps executes the same motion."""
    space = ActionSpace(
        kinds=("delta", "absolute", "discrete"), state_dim=3, state_source=(0, 1, 2)
    )
    chunk = np.random.default_rng(0).normal(size=(2, 16, 3))
    chunk[..., 2] = chunk[..., 2] > 0
    macro = quantize(chunk, q, space)
    steps = dequantize(macro, q, space, 16)
    assert steps.shape == (2, 16, 3)
    np.testing.assert_allclose(quantize(steps, q, space), macro, atol=1e-12)


def test_dequantize_fractional_q_follows_a_linear_path_and_partial_input():
    space = ActionSpace(kinds=("delta", "absolute"), state_dim=2, state_source=(0, 1))
    h = 12
    chunk = np.stack([np.full(h, 0.25), 0.1 * np.arange(1, h + 1)], axis=-1)[None]
    steps = dequantize(quantize(chunk, 1.5, space), 1.5, space, h)
    np.testing.assert_allclose(steps[:, :, 0], chunk[:, :, 0])  # constant velocity: exact
    # absolute: exact once the first macro-action has ended (before it X is held)
    np.testing.assert_allclose(steps[:, 1:, 1], chunk[:, 1:, 1])
    assert steps[0, 0, 1] == pytest.approx(0.15)
    # 3 pending macro-actions at q = 1.5 cover floor(4.5) = 4 policy steps
    assert dequantize(quantize(chunk, 1.5, space)[:, :3], 1.5, space, h).shape == (1, 4, 2)
    with pytest.raises(ValueError, match="macro must be"):
        dequantize(np.zeros((1, 3, 5)), 2.0, space, h)
