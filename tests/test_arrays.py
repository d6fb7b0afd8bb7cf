"""millsim.arrays against the numpy functions it stands in for."""
import numpy as np
import pytest

from millsim import arrays


@pytest.mark.parametrize("seed", range(5))
def test_set_operations_match_numpy(seed):
    rng = np.random.default_rng(seed)
    for size in (0, 1, 2, 7, 300, 5000):
        top = int(rng.integers(1, 10 ** (seed + 2)))
        values = rng.integers(-top, top, (size, 3) if seed % 2 else size)
        pool = rng.integers(-top, top, int(rng.integers(0, 2 * size + 1)))
        assert np.array_equal(arrays.unique(values), np.unique(values))
        assert np.array_equal(arrays.member(values, pool), np.isin(values, pool))
        assert np.array_equal(arrays.difference(values, pool), np.setdiff1d(values, pool))


def test_member_with_a_presorted_pool():
    rng = np.random.default_rng(9)
    values, pool = rng.integers(0, 50, 200), np.sort(rng.integers(0, 50, 30))
    assert np.array_equal(arrays.member(values, pool, pool_sorted=True), np.isin(values, pool))
