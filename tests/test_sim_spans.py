"""sim.spans: index arrays that run in order become slices that pick the same entries."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

import sim_fixtures  # noqa: F401  (the bpy-free package root)

spans = importlib.import_module("stunt_double.sim.spans")


@pytest.mark.parametrize("ids", [[3, 4, 5, 6], [0], np.arange(12).reshape(3, 4) + 7])
def test_a_run_in_order_is_the_slice_that_picks_it(ids):
    data = np.arange(40) * 10.0
    span = spans.consecutive(ids)
    assert isinstance(span, slice)
    np.testing.assert_array_equal(data[span], data[np.asarray(ids).ravel()])


@pytest.mark.parametrize("ids", [[], [3, 5, 6], [4, 3], [2, 2, 3]])
def test_anything_else_is_not(ids):
    assert spans.consecutive(np.asarray(ids, dtype=int)) is None
