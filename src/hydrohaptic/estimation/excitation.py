"""Exciting trajectories for identification: Fourier series optimised for the regressor's
condition number within the joint limits (Swevers et al.'s periodic excitation).

Each planar joint follows ``q_j(t) = c_j + sum_k a_jk sin(k w0 t) + b_jk (cos(k w0 t) - 1)``
(so ``q(0) = c``, the start pose). The optimiser moves the centres and coefficients; every
candidate is first scaled per joint so that it stays within ``[lower + margin, upper -
margin]`` (margin as a fraction of the range) and below ``qd_max`` (rad/s) — a projection
onto the feasible set — and is scored by ``log cond`` of the column-scaled base regressor
(:func:`hydrohaptic.estimation.identification.model_regressor`, ``dynamic`` with offsets)
on ``samples`` instants of one period. The swing is left still.

:func:`trajectory_input` tracks a trajectory on :class:`hydrohaptic.sim.Plant` (feed-forward
rate plus a proportional correction through the inverse flow model), and
:func:`record_run` logs any input like ``hydrohaptic simulate`` does.

Example
-------
>>> import hydrohaptic as hh
>>> from hydrohaptic.estimation.excitation import optimise_excitation
>>> traj, cond = optimise_excitation(hh.load_machine("excavator-20t"), period=20.0,
...                                  iterations=30, seed=0)
>>> bool(1e3 < cond < 2e3)  # 1.6e3 after 30 iterations; 1.4e3 after 100
True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize

from hydrohaptic.chain import FloatArray
from hydrohaptic.estimation.endpoint import Actuators
from hydrohaptic.estimation.identification import model_regressor
from hydrohaptic.machine import Machine


@dataclass(frozen=True)
class FourierTrajectory:
    """Band-limited periodic joint trajectory (rad, rad/s, rad/s^2).

    Attributes
    ----------
    w0 : float
        Base angular frequency, rad/s (period ``2 pi / w0``).
    centre : (n,) array
        Start pose, rad.
    a, b : (n, H) arrays
        Sine and cosine coefficients, rad.
    """

    w0: float
    centre: FloatArray
    a: FloatArray
    b: FloatArray

    @property
    def period(self) -> float:
        """Period, s."""
        return 2.0 * math.pi / self.w0

    def evaluate(self, t: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(q, qd, qdd) at times ``t`` (scalar -> (n,), (N,) -> (N, n))."""
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.arange(1, self.a.shape[1] + 1) * self.w0
        s = np.sin(tt[:, None] * k[None, :])
        c = np.cos(tt[:, None] * k[None, :])
        q = self.centre[None, :] + s @ self.a.T + (c - 1.0) @ self.b.T
        qd = (c * k) @ self.a.T - (s * k) @ self.b.T
        qdd = -(s * k**2) @ self.a.T - (c * k**2) @ self.b.T
        if np.ndim(t) == 0:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd


def _project(machine: Machine, w0: float, centre: FloatArray, a: FloatArray, b: FloatArray,
             margin: float, qd_max: float, joints: list[int]) -> FourierTrajectory:
    """Scale each joint's coefficients into the position and rate limits (see module)."""
    lo = machine.lower + margin * (machine.upper - machine.lower)
    hi = machine.upper - margin * (machine.upper - machine.lower)
    c = np.clip(centre, lo, hi)
    A = np.zeros_like(a)
    B = np.zeros_like(b)
    k = np.arange(1, a.shape[1] + 1) * w0
    tt = np.linspace(0.0, 2 * math.pi / w0, 400, endpoint=False)
    s = np.sin(tt[:, None] * k)
    co = np.cos(tt[:, None] * k)
    for j in joints:
        dq = s @ a[j] + (co - 1.0) @ b[j]
        qd = (co * k) @ a[j] - (s * k) @ b[j]
        scale = 1.0
        if dq.max() > 0:
            scale = min(scale, (hi[j] - c[j]) / dq.max())
        if dq.min() < 0:
            scale = min(scale, (lo[j] - c[j]) / dq.min())
        if np.abs(qd).max() > 0:
            scale = min(scale, qd_max / np.abs(qd).max())
        A[j] = a[j] * max(scale, 0.0)
        B[j] = b[j] * max(scale, 0.0)
    return FourierTrajectory(w0, c, A, B)


def excitation_cond(machine: Machine, traj: FourierTrajectory, samples: int = 120,
                    model: str = "dynamic", offsets: bool = True,
                    actuators: Actuators | None = None) -> float:
    """Condition number of the column-scaled stacked regressor of ``model`` over one period."""
    t = np.linspace(0.0, traj.period, samples, endpoint=False)
    q, qd, qdd = traj.evaluate(t)
    Y = model_regressor(machine, model, q, qd, qdd, actuators=actuators, offsets=offsets)
    A = Y[:, list(machine.planar_index), :].reshape(-1, Y.shape[2])
    A = A[:, np.linalg.norm(A, axis=0) > 0]
    A = A / np.linalg.norm(A, axis=0)
    sv = np.linalg.svd(A, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def optimise_excitation(machine: Machine, period: float = 20.0, harmonics: int = 3,
                        qd_max: float = 0.15, margin: float = 0.2, iterations: int = 300,
                        seed: int = 0, samples: int = 120) -> tuple[FourierTrajectory, float]:
    """Fourier trajectory of base ``period`` (s) minimising the regressor's condition number
    (Nelder-Mead on centres and coefficients after a seeded random start).

    Returns
    -------
    (FourierTrajectory, float)
        The trajectory and its condition number.
    """
    joints = list(machine.planar_index)
    n, H = machine.n, harmonics
    w0 = 2.0 * math.pi / period
    rng = np.random.default_rng(seed)
    mid = 0.5 * (machine.lower + machine.upper)
    half = 0.5 * (machine.upper - machine.lower)
    base_centre = np.where((machine.lower <= 0) & (machine.upper >= 0), 0.0, mid)

    def unpack(x: FloatArray) -> FourierTrajectory:
        centre = base_centre.copy()
        a = np.zeros((n, H))
        b = np.zeros((n, H))
        p = 0
        for j in joints:
            centre[j] = mid[j] + half[j] * math.tanh(float(x[p]))
            a[j] = x[p + 1: p + 1 + H]
            b[j] = x[p + 1 + H: p + 1 + 2 * H]
            p += 1 + 2 * H
        return _project(machine, w0, centre, a, b, margin, qd_max, joints)

    act = Actuators.from_machine(machine)

    def cost(x: FloatArray) -> float:
        c = excitation_cond(machine, unpack(x), samples, actuators=act)
        return math.log(c) if math.isfinite(c) else 1e3

    best_x, best_c = None, math.inf
    for _ in range(4):
        x0 = rng.normal(size=len(joints) * (1 + 2 * H))
        x0[:: 1 + 2 * H] *= 0.3
        c0 = cost(x0)
        if c0 < best_c:
            best_x, best_c = x0, c0
    assert best_x is not None
    res = scipy.optimize.minimize(cost, best_x, method="Nelder-Mead",
                                  options={"maxfev": iterations, "xatol": 1e-4, "fatol": 1e-4})
    x = res.x if res.fun < best_c else best_x
    traj = unpack(x)
    return traj, excitation_cond(machine, traj, samples, actuators=act)


Input = Callable[[float, Any], FloatArray]


def trajectory_input(plant: Any, traj: FourierTrajectory, k_p: float = 0.5) -> Input:
    """Valve-command input tracking ``traj`` on a :class:`hydrohaptic.sim.Plant`:
    ``qd_cmd = qd_des + k_p (q_des - q)`` (k_p in 1/s) through the inverse flow model."""
    from hydrohaptic.sim.inputs import joint_rate_to_valve

    def drive(t: float, meas: Any) -> FloatArray:
        q_des, qd_des, _ = traj.evaluate(t)
        return joint_rate_to_valve(plant, meas.q, qd_des + k_p * (q_des - meas.q))
    return drive


def record_run(plant: Any, drive: Input, duration: float, log_path: str | Path,
               seed: int = 0, log_rate: float = 200.0, **metadata: Any) -> dict[str, Any]:
    """Run ``drive`` on ``plant`` from ``reset(seed)`` at its start pose (``q0`` in
    ``metadata``) and log the topics of ``hydrohaptic simulate``
    (:func:`hydrohaptic.sim.run.run_plant`). Returns its summary."""
    from hydrohaptic.sim.run import run_plant

    q0 = metadata.pop("q0", None)
    return run_plant(plant, drive, duration, seed=seed, q0=q0, log_path=log_path,
                     log_rate=log_rate, metadata=metadata)


def run_excitation(machine: Machine, log_path: str | Path, duration: float = 40.0,
                   seed: int = 0, period: float = 20.0, iterations: int = 300,
                   log_rate: float = 200.0) -> dict[str, Any]:
    """Optimise a trajectory, run it on the simulated plant (``env="none"``) and log it."""
    from hydrohaptic.sim import Plant

    traj, cond = optimise_excitation(machine, period=period, iterations=iterations, seed=seed)
    plant = Plant(machine, env="none")
    out = record_run(plant, trajectory_input(plant, traj), duration, log_path, seed=seed,
                     log_rate=log_rate, input="excitation (optimised Fourier)",
                     q0=traj.centre, excitation_cond=cond)
    out["excitation_cond"] = cond
    return out
