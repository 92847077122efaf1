"""Robust covariance of a least-squares fit: clusters of samples and the CR2 sandwich.

Time-correlated residuals make the classic covariance too small. The fits of
:mod:`hydrohaptic.estimation.least_squares` use the bias-reduced cluster-robust sandwich
(CR2, :func:`_cr2_cov`) over clusters: one per hold (:func:`hold_clusters`), per move-hold
cycle (:func:`cycle_clusters`), or time blocks of the automatic length of
:func:`andrews_block_length`.
"""

from __future__ import annotations

import math

import numpy as np

from hydrohaptic.chain import FloatArray


def andrews_block_length(S: FloatArray, max_rho: float = 0.995) -> int:
    """Automatic block length (samples) for the cluster-robust covariance of time-series
    scores: Andrews' (1991) AR(1) plug-in bandwidth of the Bartlett (Newey-West) kernel.

    Each score column a gets its lag-one coefficient ``rho_a`` and innovation variance
    ``s_a^2``; ``alpha = sum 4 rho^2 s^4 / ((1 - rho)^6 (1 + rho)^2) / sum s^4 / (1 -
    rho)^4`` and ``L = 1.1447 (alpha N)^(1/3)``, the mean-squared-error-optimal bandwidth.
    Non-overlapping blocks of length L (batch means) are asymptotically equivalent to the
    Bartlett estimator of that bandwidth.

    Parameters
    ----------
    S : (N, p) array
        Score rows ``x_t w e_t`` in time order (equal sample spacing).
    max_rho : float
        Upper clip of the lag-one coefficients (a unit root has no finite bandwidth).

    Returns
    -------
    int
        Block length in samples, 1..N.
    """
    S = np.asarray(S, dtype=float)
    N = S.shape[0]
    if N < 3:
        return max(N, 1)
    x0, x1 = S[:-1], S[1:]
    den = np.einsum("ij,ij->j", x0, x0)
    ok = den > 0.0
    rho = np.zeros(S.shape[1])
    rho[ok] = np.einsum("ij,ij->j", x0[:, ok], x1[:, ok]) / den[ok]
    rho = np.clip(rho, -max_rho, max_rho)
    s2 = np.mean((x1 - x0 * rho) ** 2, axis=0)
    num = np.sum(4.0 * rho**2 * s2**2 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2))
    dnm = np.sum(s2**2 / (1.0 - rho) ** 4)
    if not dnm > 0.0:
        return 1
    L = 1.1447 * (num / dnm * N) ** (1.0 / 3.0)
    return int(min(max(math.ceil(L), 1), N))


def hold_clusters(t: FloatArray, q: FloatArray, gap_s: float = 0.25,
                  q_tol: float = 5e-3) -> np.ndarray:
    """Cluster ids (N,) of static samples by hold: a new hold starts where consecutive
    samples are more than ``gap_s`` (s) apart or the pose jumped by more than ``q_tol``
    (rad, any joint). At rest a seal holds a force anywhere within its static band, the
    same for the whole hold and new at the next one: samples of one hold share that error,
    so a hold is one cluster of the robust covariance."""
    tt = np.asarray(t, dtype=float)
    Q = np.asarray(q, dtype=float)
    if tt.size == 0:
        return np.zeros(0, dtype=np.int64)
    new = np.r_[False, (np.diff(tt) > gap_s) | (np.max(np.abs(np.diff(Q, axis=0)), axis=1)
                                                 > q_tol)]
    return np.cumsum(new).astype(np.int64)


def cycle_clusters(t: FloatArray, hold_t0: FloatArray) -> np.ndarray:
    """Cluster ids (N,) of move-hold cycles: a cycle starts at each hold's first sample
    (``hold_t0``, s) and runs to the next hold's; samples before the first hold are cycle 0.

    In a stop-and-go excitation every hold resets the seal friction's state (a new draw
    from the static band) and the move that follows is a new sub-experiment: the residual
    errors of a whole cycle are correlated with each other (the friction pattern of that
    move) and, to first order, independent of the other cycles'. The cycle is therefore
    the independent unit of the dynamic fits' robust covariance.
    """
    starts = np.sort(np.asarray(hold_t0, dtype=float))
    return np.searchsorted(starts, np.asarray(t, dtype=float), side="right").astype(np.int64)


def _cr2_cov(Nl: FloatArray, S: FloatArray, grams: list[FloatArray]) -> FloatArray:
    """Bias-reduced cluster-robust covariance (CR2, Bell & McCaffrey 2002) in the fit's
    scaled coordinates.

    ``Nl`` = X'WX, ``S`` (G, p) the cluster score sums ``X_g' W e_g``, ``grams`` the
    cluster Gram matrices ``B_g = X_g' W X_g``. Each cluster's residuals are
    shrunk by its leverage, ``e_g -> (I - H_gg)^(-1/2) e_g``, which in parameter space is
    ``X_g' (I - H_gg)^(-1/2) e_g = (I - B_g N^-1)^(-1/2) s_g``; with ``R = N^(1/2)``,
    ``C_g = R^-1 B_g R^-1 = Q L Q'`` the adjusted, whitened score is ``v_g = Q (1 - L)^(-1/2)
    Q' R^-1 s_g`` and ``cov = R^-1 (sum v_g v_g') R^-1``. Unbiased for independent
    clusters with equal-variance errors (CR0 underestimates by about the leverage; with
    few clusters per parameter, badly).
    """
    lam, V = np.linalg.eigh(Nl)
    lam = np.clip(lam, lam.max() * 1e-14, None)
    Rinv = (V / np.sqrt(lam)) @ V.T
    U = S @ Rinv  # rows R^-1 s_g (Rinv symmetric)
    out = np.zeros_like(Nl)
    for g, Bg in enumerate(grams):
        C = Rinv @ Bg @ Rinv
        lg, Qg = np.linalg.eigh(0.5 * (C + C.T))
        f = 1.0 / np.sqrt(np.clip(1.0 - lg, 1e-6, None))
        v = Qg @ (f * (Qg.T @ U[g]))
        out += np.outer(v, v)
    return Rinv @ out @ Rinv


def _cluster_order(cluster: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """(permutation or None, start index of each cluster) to visit clusters as slices."""
    c = np.asarray(cluster)
    perm = None
    if c.size > 1 and not np.all(c[1:] >= c[:-1]):
        perm = np.argsort(c, kind="stable")
        c = c[perm]
    starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]]) if c.size else np.zeros(0, int)
    return perm, starts
