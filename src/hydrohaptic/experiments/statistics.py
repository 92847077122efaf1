"""Statistics of force-target trials: mean error, SD and a t-distribution 95 % interval.

Seed 000 (section 4.2, Fig. 7) reports, for three subjects and three repetitions per
target, "the 95 % confidence interval for the force error is from -410 N to 125 N". Read
as a confidence interval of the *mean* error, it is ``mean +- t_{0.975, n-1} SD / sqrt(n)``;
:func:`error_stats` gives that and, for comparison, the interval that would hold 95 % of
single trials (``mean +- t SD sqrt(1 + 1/n)``, a prediction interval).

>>> s = error_stats([100.0, -200.0, 50.0, -50.0])
>>> round(s.mean, 1), s.n
(-25.0, 4)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class ErrorStats:
    """Error statistics of a set of trials, N.

    Attributes
    ----------
    n : int
        Trials.
    mean, sd : float
        Mean error (achieved - target) and its sample standard deviation.
    ci95 : (float, float)
        95 % confidence interval of the mean error (t distribution, n - 1 dof).
    pi95 : (float, float)
        95 % prediction interval of one trial's error.
    rms : float
        Root-mean-square error.
    """

    n: int
    mean: float
    sd: float
    ci95: tuple[float, float]
    pi95: tuple[float, float]
    rms: float

    def as_dict(self) -> dict[str, object]:
        """JSON-ready dict."""
        d = asdict(self)
        d["ci95"] = list(self.ci95)
        d["pi95"] = list(self.pi95)
        return d


def error_stats(errors: Sequence[float]) -> ErrorStats:
    """Statistics of force errors (N); NaN entries (failed trials) are left out.

    Raises
    ------
    ValueError
        With fewer than two finite errors.
    """
    e = np.asarray([x for x in errors if math.isfinite(x)], dtype=float)
    n = len(e)
    if n < 2:
        raise ValueError(f"need at least two finite errors, got {n}")
    mean = float(e.mean())
    sd = float(e.std(ddof=1))
    t = float(stats.t.ppf(0.975, n - 1))
    half = t * sd / math.sqrt(n)
    half_p = t * sd * math.sqrt(1.0 + 1.0 / n)
    return ErrorStats(n, mean, sd, (mean - half, mean + half), (mean - half_p, mean + half_p),
                      float(np.sqrt(np.mean(e**2))))
