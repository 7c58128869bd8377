"""Index arrays that run in order, as slices: a slice reads MuJoCo's arrays as a view, an index array copies."""
from __future__ import annotations

import numpy as np


def consecutive(ids) -> slice | None:
    """``slice(lo, lo + n)`` when ``ids`` (flattened) are ``lo, lo + 1, ..., lo + n - 1``; None otherwise.

    Args:
        ids: integer indices, any shape.

    Returns:
        The slice that picks the same entries in the same order, or None (also for no ids).
    """
    ids = np.asarray(ids).ravel()
    if not len(ids) or not np.array_equal(ids, ids[0] + np.arange(len(ids))):
        return None
    return slice(int(ids[0]), int(ids[0]) + len(ids))
