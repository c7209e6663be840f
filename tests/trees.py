"""Nested results (tuples and dicts of arrays) compared and copied leaf by leaf, for tests."""

import numpy as np


def assert_same(a, b):
    """``a`` and ``b`` have the same keys, lengths and values (arrays exactly equal)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, tuple):
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


def snapshot(out):
    """Deep copies of every array in a nested result (a step's or reset's)."""
    if isinstance(out, dict):
        return {k: snapshot(v) for k, v in out.items()}
    if isinstance(out, tuple):
        return tuple(snapshot(v) for v in out)
    return np.array(out, copy=True)
