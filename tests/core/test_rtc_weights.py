import numpy as np

from vlash.core.rtc import prefix_weights


def test_prefix_weights_match_published_example():
    w = prefix_weights(8, 2, 2)
    np.testing.assert_allclose(w, [1, 1, 0.571, 0.287, 0.115, 0.026, 0, 0], atol=1e-3)


def test_prefix_weights_edges():
    np.testing.assert_array_equal(prefix_weights(4, 0, 4), np.zeros(4))
    np.testing.assert_array_equal(prefix_weights(4, 4, 0), np.ones(4))
