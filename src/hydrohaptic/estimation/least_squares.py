"""Two-step weighted least squares with robust standard errors.

Rows of all modelled joints are stacked; a first ordinary fit gives the residual variance
of each joint, a second one weights each joint's rows by its inverse (weighted least
squares). Reported (:class:`WLSResult`): parameters, their covariance (the bias-reduced
cluster-robust sandwich, CR2, of :mod:`hydrohaptic.estimation.robust_covariance`, plus
the propagated transducer calibration uncertainty when given), the white-residual
covariance, the condition number of the column-scaled weighted regressor and the residual
RMS per joint. :func:`wls` takes a stacked regressor, :func:`wls_blocks` the reduced joint
blocks of :func:`~hydrohaptic.estimation.regressors.model_blocks` through their normal
equations (:func:`block_normals`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from hydrohaptic.chain import FloatArray
from hydrohaptic.estimation.regressors import JointBlock
from hydrohaptic.estimation.robust_covariance import _cluster_order, _cr2_cov


@dataclass
class WLSResult:
    """Weighted least-squares solution with its statistics.

    Attributes
    ----------
    theta : (p,) array
    cov : (p, p) array
        Parameter covariance (cluster-robust, plus calibration if given).
    cov_white : (p, p) array
        Classic ``(A^T W A)^-1`` with ``W = 1 / sigma_j^2`` (white residuals).
    cond : float
        Condition number of the weighted regressor with unit-norm columns.
    sigma : (n_groups,) array
        Residual RMS per row group (joint), N m.
    """

    theta: FloatArray
    cov: FloatArray
    cov_white: FloatArray
    cond: float
    sigma: FloatArray


def wls(A: FloatArray, b: FloatArray, group: np.ndarray, cluster: np.ndarray | None = None,
        calibration: FloatArray | None = None, calibration_var: FloatArray | None = None
        ) -> WLSResult:
    """Two-step weighted least squares ``min sum_r w_g(r) (A_r theta - b_r)^2``.

    Parameters
    ----------
    A : (R, p) array
        Stacked regressor rows.
    b : (R,) array
        Measured torques.
    group : (R,) int array
        Row group (joint) of each row; each group gets weight ``1 / sigma_g^2`` from the
        residuals of an unweighted first fit.
    cluster : (R,) int array, optional
        Block of each row for the cluster-robust covariance, bias-reduced (CR2,
        :func:`~hydrohaptic.estimation.robust_covariance._cr2_cov`); default: every row
        its own (HC0).
    calibration : (R, c) array, optional
        Sensitivity of ``b`` to each of c calibration errors (e.g. transducer offsets and
        gains), with variances ``calibration_var`` (c,): propagated into ``cov``.

    The normal equations are solved on unit-norm columns by Cholesky (the condition number
    of the scaled normal matrix is ``cond**2``; a warning-free fallback to lstsq is used
    when Cholesky fails).
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    scale = np.sqrt(np.einsum("ij,ij->j", A, A))
    scale[scale == 0.0] = 1.0
    As = A / scale

    def solve(w: FloatArray) -> tuple[FloatArray, FloatArray]:
        Aw = As * w[:, None]
        Nm = Aw.T @ As
        rhs = Aw.T @ b
        try:
            cf = scipy.linalg.cho_factor(Nm)
            x = scipy.linalg.cho_solve(cf, rhs)
        except np.linalg.LinAlgError:
            x = np.linalg.lstsq(As * np.sqrt(w)[:, None], b * np.sqrt(w), rcond=None)[0]
        return x, Nm

    groups = np.unique(group)
    w = np.ones(len(b))
    x, _ = solve(w)
    e = b - As @ x
    sigma = np.zeros(int(groups.max()) + 1 if groups.size else 0)
    for gi in groups:
        sel = group == gi
        sigma[gi] = max(float(np.sqrt(np.mean(e[sel] ** 2))), 1e-300)
    w = 1.0 / sigma[group] ** 2
    x, Nm = solve(w)
    e = b - As @ x
    for gi in groups:
        sel = group == gi
        sigma[gi] = float(np.sqrt(np.mean(e[sel] ** 2)))
    Ninv = np.linalg.pinv(Nm)
    # scaled weighted regressor's singular values -> condition number
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(Nm / np.mean(w)), 0.0, None))
    cond = float(sv[-1] / sv[0]) if sv[0] > 0 else float("inf")
    # white-residual covariance with the refit variances
    cov_white = Ninv * float(np.sum(w * e**2) / max(len(b) - len(x), 1))
    # robust sandwich: per row (HC0), or bias-reduced cluster-robust (CR2)
    score = As * (w * e)[:, None]
    if cluster is None:
        cov = Ninv @ (score.T @ score) @ Ninv
    else:
        perm, starts = _cluster_order(np.asarray(cluster))
        Aw_all = As * w[:, None]
        if perm is not None:
            score, Aw_all, As_c = score[perm], Aw_all[perm], As[perm]
        else:
            As_c = As
        Sg = np.add.reduceat(score, starts, axis=0)
        ends = np.r_[starts[1:], len(score)]
        grams = [Aw_all[a:z].T @ As_c[a:z] for a, z in zip(starts, ends, strict=True)]
        cov = _cr2_cov(Nm, Sg, grams)
    if calibration is not None and calibration_var is not None:
        L = Ninv @ ((As * w[:, None]).T @ np.asarray(calibration, dtype=float))
        cov = cov + (L * np.asarray(calibration_var)[None, :]) @ L.T
    D = np.diag(1.0 / scale)
    return WLSResult(theta=x / scale, cov=D @ cov @ D, cov_white=D @ cov_white @ D,
                     cond=cond, sigma=sigma)


def _solve_normal(Nm: FloatArray, rhs: FloatArray) -> FloatArray:
    try:
        cf = scipy.linalg.cho_factor(Nm)
        return np.asarray(scipy.linalg.cho_solve(cf, rhs))
    except np.linalg.LinAlgError:
        return np.asarray(np.linalg.lstsq(Nm, rhs, rcond=None)[0])


@dataclass
class BlockNormals:
    """Per-block normal-equation pieces of the stacked rows of joint blocks
    (:class:`~hydrohaptic.estimation.regressors.JointBlock`).

    Attributes
    ----------
    grams : list of (p_j, p_j) arrays
        ``A_j^T K_j A_j`` (``K_j``: the kept rows).
    rhs : list of (p_j,) arrays
        ``A_j^T K_j tau_j``.
    btb : list of float
        ``tau_j^T K_j tau_j``.
    counts : list of float
        Kept rows per block.
    G : (p, p) array
        Sum of the grams: the Gram matrix of the stacked (unweighted, unscaled) regressor.
    """

    grams: list[FloatArray]
    rhs: list[FloatArray]
    btb: list[float]
    counts: list[float]
    G: FloatArray


def _cols_index(cols: np.ndarray) -> slice | np.ndarray:
    """A slice where the columns are a contiguous range (no fancy-index copies)."""
    c = np.asarray(cols)
    if c.size and np.all(np.diff(c) == 1):
        return slice(int(c[0]), int(c[-1]) + 1)
    return c


def block_normals(blocks: list[JointBlock], p: int, tau: FloatArray,
                  keep: np.ndarray | None = None) -> BlockNormals:
    """One pass over the data: each block's Gram matrix, right-hand side and ``tau^T tau``."""
    out = BlockNormals([], [], [], [], np.zeros((p, p)))
    for b in blocks:
        bj = tau[:, b.joint]
        if keep is None:
            Aw, bw, n = b.A, bj, float(len(bj))
        else:
            kj = keep[:, b.joint]
            Aw, bw, n = b.A * kj[:, None], bj * kj, float(np.count_nonzero(kj))
        Gj = Aw.T @ b.A
        out.grams.append(Gj)
        out.rhs.append(Aw.T @ bj)
        out.btb.append(float(bw @ bj))
        out.counts.append(n)
        out.G[np.ix_(b.cols, b.cols)] += Gj
    return out


def wls_blocks(blocks: list[JointBlock], p: int, tau: FloatArray,
               keep: np.ndarray | None = None, live: np.ndarray | None = None,
               cluster: np.ndarray | Callable[[FloatArray], np.ndarray] | None = None,
               calibration: FloatArray | None = None,
               calibration_var: FloatArray | None = None,
               normals: BlockNormals | None = None) -> WLSResult:
    """:func:`wls` on the stacked rows of reduced joint blocks, from normal equations.

    Each joint's rows form one weight group. The blocks' Gram matrices are formed once
    (:func:`block_normals`; both solves reuse them, the first fit's residual variances come
    from them too), and the residuals and robust scores of the final fit are computed block
    by block, so no (N, n, p) or stacked (R, p) array is made.

    Parameters
    ----------
    blocks : list of JointBlock
    p : int
        Number of parameters.
    tau : (N, n) array
        Joint torques, N m.
    keep : (N, n) bool array, optional
        Joint equations to use.
    live : (p,) bool array, optional
        Parameters to fit (the others are fixed at 0).
    cluster : (N,) int array or callable, optional
        Cluster of each sample for the robust covariance, bias-reduced (CR2,
        :func:`~hydrohaptic.estimation.robust_covariance._cr2_cov`); default: each sample
        its own (HC0). A callable gets the score rows ``x_t w e_t`` (N, p_live) of the
        final fit, in scaled coordinates, and returns the ids (e.g. blocks of
        :func:`~hydrohaptic.estimation.robust_covariance.andrews_block_length`).
    calibration : (N, n, c) array, optional
        Torque sensitivities to calibration errors of variances ``calibration_var`` (c,).
    normals : BlockNormals, optional
        Precomputed :func:`block_normals` of these arguments.

    Returns
    -------
    WLSResult
        On the live parameters (``sigma`` per block, block order).
    """
    tau = np.asarray(tau, dtype=float)
    nm = normals if normals is not None else block_normals(blocks, p, tau, keep)
    live = np.ones(p, dtype=bool) if live is None else np.asarray(live, dtype=bool)
    L = np.flatnonzero(live)
    scale = np.sqrt(np.clip(np.diag(nm.G), 0.0, None))
    scale[scale == 0.0] = 1.0
    counts = np.array(nm.counts)
    R = float(counts.sum())
    kk = [None if keep is None else keep[:, b.joint] for b in blocks]
    ix = [_cols_index(b.cols) for b in blocks]

    def solve(w: FloatArray) -> tuple[FloatArray, FloatArray]:
        Nm = np.zeros((p, p))
        rhs = np.zeros(p)
        for b, Gj, rj, wj in zip(blocks, nm.grams, nm.rhs, w, strict=True):
            Nm[np.ix_(b.cols, b.cols)] += wj * Gj
            rhs[b.cols] += wj * rj
        Nm = Nm / np.outer(scale, scale)
        rhs = rhs / scale
        Nl = Nm[np.ix_(L, L)]
        x = np.zeros(p)
        x[L] = _solve_normal(Nl, rhs[L])
        return x / scale, Nl

    def residual(k: int, theta: FloatArray) -> FloatArray:
        b = blocks[k]
        return np.asarray(tau[:, b.joint] - b.A @ theta[b.cols])

    def sse(k: int, e: FloatArray) -> float:
        return float(e @ e if kk[k] is None else e[kk[k]] @ e[kk[k]])

    theta, _ = solve(np.ones(len(blocks)))
    sigma = np.zeros(len(blocks))
    for k, b in enumerate(blocks):
        x = theta[b.cols]
        s2 = nm.btb[k] - 2.0 * float(x @ nm.rhs[k]) + float(x @ nm.grams[k] @ x)
        if s2 < 1e-6 * nm.btb[k]:  # cancellation: form the residuals
            s2 = sse(k, residual(k, theta))
        sigma[k] = max(np.sqrt(max(s2, 0.0) / max(counts[k], 1.0)), 1e-300)
    w = 1.0 / sigma**2
    theta, Nl = solve(w)
    es = [residual(k, theta) for k in range(len(blocks))]
    sigma = np.array([np.sqrt(sse(k, e) / max(counts[k], 1.0)) for k, e in enumerate(es)])
    Ninv = np.linalg.pinv(Nl)
    w_mean = float(np.dot(w, counts) / R)
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(Nl / w_mean), 0.0, None))
    cond = float(sv[-1] / sv[0]) if sv[0] > 0 else float("inf")
    sse_w = float(np.dot(w, sigma**2 * counts))
    cov_white = Ninv * sse_w / max(R - len(L), 1.0)
    S = np.zeros((tau.shape[0], p))
    for k, (b, e) in enumerate(zip(blocks, es, strict=True)):
        f = w[k] * e if kk[k] is None else w[k] * kk[k] * e
        S[:, ix[k]] += b.A * f[:, None]
    S = S[:, L] if len(L) < p else S
    sl = scale[L]
    if callable(cluster):
        cluster = np.asarray(cluster(S / sl))
    if cluster is None:
        cov = Ninv @ ((S.T @ S) / np.outer(sl, sl)) @ Ninv
    else:
        perm, starts = _cluster_order(np.asarray(cluster))
        ends = np.r_[starts[1:], S.shape[0]]
        Sg = np.add.reduceat(S if perm is None else S[perm], starts, axis=0) / sl
        grams = [np.zeros((len(L), len(L))) for _ in starts]
        pos = {int(c): r for r, c in enumerate(L)}
        for k, b in enumerate(blocks):
            f = np.full(tau.shape[0], w[k]) if kk[k] is None else w[k] * kk[k]
            A = b.A if perm is None else b.A[perm]
            f = f if perm is None else f[perm]
            at = [r for r, c in enumerate(b.cols) if int(c) in pos]
            dst = np.array([pos[int(b.cols[r])] for r in at], dtype=int)
            Ak = A[:, at] / scale[b.cols[at]]
            Awk = Ak * f[:, None]
            for g, (a0, z0) in enumerate(zip(starts, ends, strict=True)):
                grams[g][np.ix_(dst, dst)] += Awk[a0:z0].T @ Ak[a0:z0]
        cov = _cr2_cov(Nl, Sg, grams)
    if calibration is not None and calibration_var is not None:
        cal = np.asarray(calibration, dtype=float)
        M = np.zeros((p, cal.shape[2]))
        for k, b in enumerate(blocks):
            Aw = b.A * w[k] if kk[k] is None else b.A * (w[k] * kk[k])[:, None]
            M[b.cols] += Aw.T @ cal[:, b.joint, :]
        Lc = Ninv @ (M[L] / sl[:, None])
        cov = cov + (Lc * np.asarray(calibration_var)[None, :]) @ Lc.T
    D = np.diag(1.0 / sl)
    return WLSResult(theta=theta[L], cov=D @ cov @ D, cov_white=D @ cov_white @ D,
                     cond=cond, sigma=sigma)
