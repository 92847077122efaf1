"""Operators, schemes, masters and the hand give the outputs recorded from the code before
the per-tick rewrite (``reference_runs.py``), on seeded random inputs with NaN, missing and
wrong-length samples, clutch changes and trial stops."""

from __future__ import annotations

import numpy as np
import pytest

from .reference_runs import STEPS_FILE, step_outputs


@pytest.fixture(scope="module")
def outputs() -> dict[str, np.ndarray]:
    return step_outputs()


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(STEPS_FILE) as f:
        return {k: f[k] for k in f.files}


def test_same_cases(outputs: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> None:
    assert sorted(outputs) == sorted(reference)


@pytest.mark.parametrize("group", ["ft/", "reach/", "scheme/", "master/", "hand"])
def test_identical_to_reference(outputs: dict[str, np.ndarray],
                                reference: dict[str, np.ndarray], group: str) -> None:
    keys = [k for k in reference if k.startswith(group)]
    assert keys
    for k in keys:
        np.testing.assert_array_equal(outputs[k], reference[k], err_msg=k)
