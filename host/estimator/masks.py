"""Whole-batch tests of boolean masks (B,) that stay cheap for a batch of one.

`mask.all()` / `mask.any()` go through a ufunc reduction (~1.2 µs each on a tiny array, several
per bearing); `np.count_nonzero` answers the same question in ~0.3 µs at any batch size, and a
one-element mask (the daemon's batch of one, ~20 tests per bearing) is read with `.item()`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["every", "some"]


def every(mask: NDArray[np.bool_]) -> bool:
    """True when every element of `mask` is True (True for an empty mask)."""
    if mask.size == 1:  # the daemon's batch of one: .item() is ~0.1 µs, a plain C call
        return bool(mask.item())
    return int(np.count_nonzero(mask)) == mask.size


def some(mask: NDArray[np.bool_]) -> bool:
    """True when at least one element of `mask` is True."""
    if mask.size == 1:
        return bool(mask.item())
    return int(np.count_nonzero(mask)) != 0
