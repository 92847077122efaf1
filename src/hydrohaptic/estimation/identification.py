"""Identification of the arm's model from joint angles and actuator torques.

The front of the identification: :func:`identify_torques` fits one of the models of
:mod:`hydrohaptic.estimation.regressors` (``MODELS``, each linear in its parameters,
``tau_act = Y(q, qd, qdd) theta``) to measured joint torques by the two-step weighted least
squares of :mod:`hydrohaptic.estimation.least_squares` (:func:`wls_blocks`), with robust
standard errors (``std``: the bias-reduced cluster-robust sandwich, CR2, over the given
clusters, e.g. one per hold (:func:`hold_clusters`), or over time blocks of the automatic
length of :func:`andrews_block_length`, so that time-correlated residuals count, plus the
propagated transducer calibration uncertainty when given; see
:mod:`hydrohaptic.estimation.robust_covariance`), and returns an
:class:`Identification`: parameters, standard errors, the condition number of the
column-scaled weighted regressor and the residual RMS per joint. :func:`static_mask`
selects the static samples of the static models.

Every name of those modules that this module had before they were split off is still
importable from here.

Example
-------
>>> import numpy as np, hydrohaptic as hh
>>> from hydrohaptic.estimation.identification import identify_torques, model_parameters
>>> m = hh.load_machine("excavator-20t")
>>> rng = np.random.default_rng(0)
>>> q = rng.uniform(m.lower, m.upper, size=(200, 4)); q[:, 0] = 0.0
>>> z = np.zeros_like(q)
>>> res = identify_torques(m, "gravity", q, z, z, m.gravity_torque(q))
>>> bool(np.allclose(res.params, model_parameters(m, "gravity"), rtol=1e-9))
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hydrohaptic.chain import FloatArray
from hydrohaptic.estimation.endpoint import Actuators, actuator_names
from hydrohaptic.estimation.least_squares import (
    BlockNormals,
    WLSResult,
    block_normals,
    wls,
    wls_blocks,
)
from hydrohaptic.estimation.regressors import (
    MODELS,
    STATIC_MODELS,
    V_EPS,
    JointBlock,
    actuator_parameter_groups,
    data_base_columns,
    gram_base_columns,
    model_blocks,
    model_parameters,
    model_regressor,
    model_torque,
    parameter_names,
    planar_base_parameters,
    planar_dynamic_regressor,
)
from hydrohaptic.estimation.robust_covariance import (
    andrews_block_length,
    cycle_clusters,
    hold_clusters,
)
from hydrohaptic.machine import Machine

__all__ = [
    "MODELS", "STATIC_MODELS", "V_EPS", "BlockNormals", "Identification", "JointBlock",
    "WLSResult", "andrews_block_length", "block_normals", "cycle_clusters",
    "data_base_columns", "gram_base_columns", "hold_clusters", "identify_torques",
    "model_blocks", "model_parameters", "model_regressor", "model_torque",
    "parameter_names", "planar_base_parameters", "planar_dynamic_regressor", "static_mask",
    "wls", "wls_blocks",
]


# --------------------------------------------------------------------------- samples


def static_mask(qd: FloatArray, qdd: FloatArray, qd_max: float = 0.01,
                qdd_max: float = 0.05) -> np.ndarray:
    """Seed 000's "sorted to obtain static values only": samples whose every joint rate is
    below ``qd_max`` (rad/s) and every acceleration below ``qdd_max`` (rad/s^2)."""
    return np.asarray((np.max(np.abs(qd), axis=1) < qd_max)
                      & (np.max(np.abs(qdd), axis=1) < qdd_max))


@dataclass
class Identification:
    """An identified model: what :func:`identify_torques` returns and PARAMS.toml stores.

    Attributes
    ----------
    machine : str
    model : str
        One of ``MODELS``.
    names : tuple of str
    params, std : (p,) arrays
        Estimates and standard errors (units per parameter, see the module docstring).
    cond : float
        Condition number of the (column-scaled, weighted) regressor.
    residual_rms : dict
        Joint name -> residual RMS of the fit, N m.
    n_samples : int
        Samples used.
    offsets : bool
        Whether the last ``n_actuators`` parameters are per-actuator force offsets.
    actuator_names : tuple of str
    extra : dict
        Anything else worth recording (selection thresholds, filter cutoff, ...).
    """

    machine: str
    model: str
    names: tuple[str, ...]
    params: FloatArray
    std: FloatArray
    cond: float
    residual_rms: dict[str, float]
    n_samples: int
    offsets: bool = False
    actuator_names: tuple[str, ...] = ()
    std_white: FloatArray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary: ``params`` and ``std`` by name, ``cond``, residuals."""
        return {
            "machine": self.machine,
            "model": self.model,
            "params": dict(zip(self.names, map(float, self.params), strict=True)),
            "std": dict(zip(self.names, map(float, self.std), strict=True)),
            "cond": self.cond,
            "residual_rms_Nm": self.residual_rms,
            "n_samples": self.n_samples,
            **self.extra,
        }

    def rigid_count(self) -> int:
        """Number of rigid-body parameters (the leading ones)."""
        groups = actuator_parameter_groups(self.model, self.offsets)
        return len(self.params) - len(groups) * len(self.actuator_names)

    def torque(self, machine: Machine, q: FloatArray, qd: FloatArray, qdd: FloatArray,
               actuators: Actuators | None = None, with_offsets: bool = True) -> FloatArray:
        """Model joint torques (N, n), N m: what the actuators must supply in free motion."""
        theta = np.array(self.params, dtype=float)
        if self.offsets and not with_offsets:
            theta[-len(self.actuator_names):] = 0.0
        return model_torque(machine, self.model, theta, q, qd, qdd, actuators, self.offsets)


def identify_torques(machine: Machine, model: str, q: FloatArray, qd: FloatArray,
                     qdd: FloatArray, tau: FloatArray, actuators: Actuators | None = None,
                     offsets: bool = False, t: FloatArray | None = None,
                     block_s: float | None = None,
                     calibration: FloatArray | None = None,
                     calibration_var: FloatArray | None = None,
                     rows: np.ndarray | None = None,
                     cluster: np.ndarray | None = None,
                     holds: np.ndarray | None = None) -> Identification:
    """Fit ``model`` to joint torques ``tau`` (N, n), N m, at states (q, qd, qdd).

    Samples are used as given (select static ones beforehand for the static models, see
    :func:`static_mask`). ``rows`` (N, n) bool optionally drops single joint equations
    (e.g. where friction is undetermined). Robust standard errors (bias-reduced CR2):
    ``cluster`` (N,) int gives the clusters (e.g. :func:`hold_clusters`); else ``t`` (s,
    equally spaced samples in time order) groups samples into blocks of ``block_s`` s,
    by default of the automatic length of :func:`andrews_block_length` for this fit's
    scores; ``holds`` (N,) int (hold id, -1 for motion) makes each hold one cluster of
    its own within that; neither: per sample. ``calibration`` (N, n, c) / ``calibration_var`` (c,):
    see :func:`wls`. ``extra`` records ``se_clusters`` and ``se_block_s``.
    """
    act = actuators
    groups = actuator_parameter_groups(model, offsets)
    if act is None and groups:
        act = Actuators.from_machine(machine)
    act_names = act.names if act is not None else actuator_names(machine)
    n_act = len(act_names)
    blocks, p = model_blocks(machine, model, q, qd, qdd, act, offsets)
    TAU = np.asarray(tau, dtype=float)
    N, n = TAU.shape
    keep = None if rows is None else np.asarray(rows, dtype=bool)
    info: dict[str, Any] = {}
    clus: np.ndarray | Callable[[FloatArray], np.ndarray] | None = None
    if cluster is not None:
        clus = np.asarray(cluster)
        if clus.shape != (N,):
            raise ValueError(f"cluster must hold one id per sample ({N}), got shape "
                             f"{clus.shape}")
    elif t is not None:
        tt = np.asarray(t, dtype=float)
        hid = None if holds is None else np.asarray(holds, dtype=np.int64)

        def with_holds(ids: np.ndarray) -> np.ndarray:
            # a hold is one cluster, whatever the block boundaries
            if hid is None or not np.any(hid >= 0):
                return ids
            out = ids.copy()
            out[hid >= 0] = int(ids.max()) + 1 + hid[hid >= 0]
            return np.unique(out, return_inverse=True)[1].astype(np.int64)

        if block_s is not None:
            clus = with_holds(np.floor((tt - tt[0]) / block_s).astype(np.int64))
            info["se_block_s"] = float(block_s)
        else:
            dt = float(np.median(np.diff(tt))) if len(tt) > 1 else 1.0

            def auto_blocks(S: FloatArray) -> np.ndarray:
                L = andrews_block_length(S)
                info["se_block_s"] = L * dt
                ids = with_holds(np.asarray(np.arange(len(tt)) // L, dtype=np.int64))
                info["se_clusters"] = int(np.unique(ids).size)
                return ids

            clus = auto_blocks
    names = parameter_names(machine, model, act, offsets)
    n_rigid = p - len(groups) * n_act
    nm = block_normals(blocks, p, TAU, keep)
    # joints without a nonzero (kept) entry, e.g. an actuator the data never move, carry
    # no rows
    used = [k for k, Gj in enumerate(nm.grams) if np.trace(Gj) > 0.0]
    if len(used) < len(blocks):
        blocks = [blocks[k] for k in used]
        nm = BlockNormals([nm.grams[k] for k in used], [nm.rhs[k] for k in used],
                          [nm.btb[k] for k in used], [nm.counts[k] for k in used], nm.G)
    # actuator terms (friction, offsets) of an actuator the data never move are fixed at 0
    live = np.ones(p, dtype=bool)
    live[n_rigid:] = np.diag(nm.G)[n_rigid:] > 0.0
    cols = gram_base_columns(nm.G[np.ix_(live, live)])
    if len(cols) < int(live.sum()):
        idx = np.flatnonzero(live)
        missing = [names[c] for c in idx if c not in set(idx[cols].tolist())]
        raise ValueError(f"the data do not excite all parameters of model {model!r}: "
                         f"not identifiable: {', '.join(missing)}")
    res = wls_blocks(blocks, p, TAU, keep, live, clus, calibration, calibration_var,
                     normals=nm)
    theta = np.zeros(p)
    std = np.zeros(p)
    std_white = np.zeros(p)
    theta[live] = res.theta
    std[live] = np.sqrt(np.clip(np.diag(res.cov), 0.0, None))
    std_white[live] = np.sqrt(np.clip(np.diag(res.cov_white), 0.0, None))
    resid = {machine.joint_names[b.joint]: float(sg) for b, sg in zip(blocks, res.sigma,
                                                                         strict=True)}
    ident = Identification(
        machine=machine.name, model=model, names=names, params=theta, std=std, cond=res.cond,
        residual_rms=resid, n_samples=int(N), offsets=offsets, actuator_names=act_names,
        std_white=std_white)
    if not live.all():
        ident.extra["fixed_zero"] = [names[c] for c in np.flatnonzero(~live)]
    if isinstance(clus, np.ndarray):
        info["se_clusters"] = int(np.unique(clus).size)
    ident.extra.update(info)
    return ident
