import pytest

from vlash.core.offsets import OffsetOutOfRangeError, delay_steps, select_offset


def test_delay_steps_rounds_up_with_float_tolerance():
    assert delay_steps(0.0, 0.02) == 0
    assert delay_steps(0.04, 0.02) == 2
    assert delay_steps(0.041, 0.02) == 3
    assert delay_steps(0.0199, 0.02) == 1


def test_smallest_trained_offset_covering_delay():
    c = select_offset(0.05, 0.02, [0, 1, 2, 3, 4])
    assert (c.delay_steps, c.offset, c.in_range) == (3, 3, True)
    c = select_offset(0.05, 0.02, [0, 2, 4])
    assert c.offset == 4


def test_latency_beyond_trained_range_is_reported():
    c = select_offset(0.2, 0.02, [0, 1, 2, 3])
    assert (c.delay_steps, c.offset, c.in_range) == (10, 3, False)
    assert "exceeds the largest trained offset 3" in c.report()
    with pytest.raises(OffsetOutOfRangeError, match="exceeds"):
        select_offset(0.2, 0.02, [0, 1, 2, 3], strict=True)


def test_bad_inputs():
    with pytest.raises(ValueError):
        select_offset(0.1, 0.0, [0])
    with pytest.raises(ValueError):
        select_offset(float("nan"), 0.02, [0])
    with pytest.raises(ValueError, match="empty"):
        select_offset(0.1, 0.02, [])
