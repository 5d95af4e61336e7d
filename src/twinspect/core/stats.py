"""Order statistics for the per-frame hot paths.

:func:`numpy.median` partitions around two ranks (and the last element, to find NaN) in one call, which takes
numpy's generic multi-rank selection: about ten times slower than a single-rank :func:`numpy.partition`. A
frame's verdicts take a hundred medians, so the pipeline uses :func:`median` below: the same value as
``numpy.median`` (the two middle order statistics and their mean in the array's own precision), from one
single-rank partition and a maximum.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from twinspect.core.errors import FrameError

__all__ = ["median", "median_columns", "counted_median"]


def median(values: ArrayLike) -> float:
    """The median of ``values`` (all elements), equal to ``float(numpy.median(values))``.

    NaN when ``values`` is empty or holds a NaN (numpy also warns on an empty input; this does not).
    """
    x = np.asarray(values).ravel()
    n = x.size
    if n == 0 or (x.dtype.kind in "fc" and np.isnan(x).any()):
        return float("nan")
    k = n // 2
    part = np.partition(x, k)
    if n % 2:
        return float(part[k])
    # the element below the upper middle one: the largest of those the partition put before it
    pair = np.array([part[:k].max(), part[k]], dtype=x.dtype)
    return float(pair.mean())


def median_columns(values: ArrayLike) -> np.ndarray:
    """(m,) medians of the columns of an (n, m) array, equal to ``numpy.median(values, axis=0)`` (in the array's
    precision for floats, float64 otherwise)."""
    x = np.asarray(values)
    if x.ndim != 2:
        raise FrameError(f"median_columns expects an (n, m) array, got shape {x.shape}")
    dtype = x.dtype if x.dtype.kind == "f" else np.dtype(np.float64)
    return np.array([median(x[:, j]) for j in range(x.shape[1])], dtype)


def counted_median(values: np.ndarray, counts: ArrayLike) -> np.ndarray:
    """Medians of multisets given as counts: row ``r`` holds ``counts[r, i]`` copies of ``values[i]``.

    Equal to :func:`median` of each row's multiset, bit for bit (the middle element, or the float mean of the two
    middle ones in ``values``' precision; NaN for an empty row), without expanding it: what a histogram of bytes
    (or of any small set of values) gives in one pass over the pixels.

    Parameters
    ----------
    values : (m,) float, ascending
    counts : (..., m) int

    Returns
    -------
    (...) array of ``values``' dtype
    """
    v = np.asarray(values)
    cum = np.cumsum(np.asarray(counts), axis=-1)
    n = cum[..., -1]
    k = (n // 2)[..., None]
    upper = v[np.argmax(cum > k, axis=-1)]
    lower = v[np.argmax(cum > k - 1, axis=-1)]
    out = np.where(n % 2 == 1, upper, np.stack([lower, upper], axis=-1).mean(axis=-1))
    return np.where(n > 0, out, np.nan).astype(v.dtype)
