"""The hot-path median equals numpy's, value for value (the pipeline's answers must not move)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from twinspect.core.stats import median, median_columns

finite32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)


@settings(max_examples=300, deadline=None)
@given(arrays(np.float32, st.integers(1, 300), elements=finite32))
def test_median_equals_numpy_float32(x):
    assert median(x) == float(np.median(x))


@settings(max_examples=200, deadline=None)
@given(arrays(np.int64, st.integers(1, 200), elements=st.integers(-1000, 1000)))
def test_median_equals_numpy_ints(x):
    assert median(x) == float(np.median(x))


def test_median_nan_and_empty():
    assert np.isnan(median(np.array([1.0, np.nan, 2.0])))
    assert np.isnan(median(np.array([], np.float32)))
    assert median([3, 1, 2, 10]) == 2.5


def test_median_columns_keeps_the_precision():
    x = np.random.default_rng(0).normal(size=(51, 3)).astype(np.float32)
    m = median_columns(x)
    assert m.dtype == np.float32 and np.array_equal(m, np.median(x, axis=0))
    assert np.array_equal(median_columns(x[:50]), np.median(x[:50], axis=0))
