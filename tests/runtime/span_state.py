"""What the spans' tests compare: two states of a run (with and without spans) item by
item, arrays to the bit."""

from __future__ import annotations

from typing import Any

import numpy as np


def assert_same(fast: dict[str, Any], ref: dict[str, Any]) -> None:
    """Every item of ``ref`` equal in ``fast`` (arrays to the bit, the key named)."""
    assert fast.keys() == ref.keys()
    for key in ref:
        if isinstance(ref[key], np.ndarray):
            np.testing.assert_array_equal(fast[key], ref[key], err_msg=key)
        else:
            assert fast[key] == ref[key], key
