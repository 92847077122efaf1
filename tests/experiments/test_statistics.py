"""Trial statistics against scipy's t interval and a hand computation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from hydrohaptic.experiments.statistics import error_stats


def test_ci95_is_the_t_interval_of_the_mean() -> None:
    rng = np.random.default_rng(0)
    e = rng.normal(-140.0, 700.0, size=27)
    s = error_stats(list(e))
    lo, hi = stats.t.interval(0.95, len(e) - 1, loc=e.mean(), scale=stats.sem(e))
    assert s.ci95 == pytest.approx((lo, hi), rel=1e-12)
    assert s.sd == pytest.approx(e.std(ddof=1))
    assert s.pi95[0] < s.ci95[0] and s.pi95[1] > s.ci95[1]
    assert s.rms == pytest.approx(math.sqrt(np.mean(e**2)))


def test_nan_trials_are_left_out_and_too_few_raise() -> None:
    assert error_stats([1.0, math.nan, 3.0]).n == 2
    with pytest.raises(ValueError, match="at least two"):
        error_stats([1.0, math.nan])
