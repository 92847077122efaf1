"""Forward kinematics, Jacobians and coordinated (inverse-Jacobian) rate control.

Pure functions over a :class:`~hydrohaptic.chain.Chain` and joint angles. Frames: ``B`` is
the base (ground, z up); the cabin/operator frame ``C`` turns with the swing joint, so a
tip velocity commanded "forward" in the cabin always points along the boom's plane.

Seed 000 (Parker et al., ICRA 1993, section 2) maps the operator's command to joint rates
with the inverse Jacobian; here it is damped (Nakamura & Hanafusa's damped least squares)
so that it stays bounded near singular poses, and Yoshikawa's manipulability
``w = sqrt(det(J J^T))`` is reported with every mapping.

Example
-------
>>> import numpy as np, hydrohaptic as hh
>>> m = hh.load_machine("excavator-20t")
>>> p_tip_B = m.forward_kinematics(np.zeros(4))
>>> p_tip_B.shape
(3,)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydrohaptic.chain import Chain, FloatArray, axis_angle_matrix


def _as_q(chain: Chain, q: FloatArray) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.shape != (chain.n,):
        raise ValueError(f"q must have shape ({chain.n},) for joints {chain.joint_names}, "
                         f"got {q.shape}")
    return q


def joint_poses(chain: Chain, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Poses of the moving joint frames in the base frame.

    Parameters
    ----------
    chain : Chain
    q : (n,) array
        Joint angles, rad.

    Returns
    -------
    R_B : (n, 3, 3) array
        Orientation of each joint (link) frame in B.
    p_B : (n, 3) array
        Origin of each joint frame in B, m.
    """
    q = _as_q(chain, q)
    n = chain.n
    R_B = np.empty((n, 3, 3))
    p_B = np.empty((n, 3))
    R = np.eye(3)
    p = np.zeros(3)
    for i in range(n):
        p = p + R @ chain.p_origin[i]
        R = R @ chain.R_origin[i] @ axis_angle_matrix(chain.axis[i], q[i])
        R_B[i] = R
        p_B[i] = p
    return R_B, p_B


def link_frames(chain: Chain, q: FloatArray) -> dict[str, tuple[FloatArray, FloatArray]]:
    """Pose (R_B, p_B) of every link frame, moving and fixed, and of the tool point.

    The tool entry is named ``"tool"`` and carries the orientation of its link.
    """
    R_B, p_B = joint_poses(chain, q)
    frames: dict[str, tuple[FloatArray, FloatArray]] = {}
    for i, name in enumerate(chain.link_names):
        frames[name] = (R_B[i], p_B[i])
    for name, k, R_f, p_f in chain.fixed_links:
        frames[name] = (R_B[k] @ R_f, p_B[k] + R_B[k] @ p_f)
    k = chain.tool_index
    frames["tool"] = (R_B[k], p_B[k] + R_B[k] @ chain.p_tool)
    return frames


def forward_kinematics(chain: Chain, q: FloatArray) -> FloatArray:
    """Tool-point position in the base frame, m, shape (3,)."""
    R_B, p_B = joint_poses(chain, q)
    k = chain.tool_index
    return p_B[k] + R_B[k] @ chain.p_tool


def jacobian_full(chain: Chain, q: FloatArray) -> FloatArray:
    """Geometric Jacobian of the tool point in B: rows 0-2 linear (m/rad), 3-5 angular.

    Joints beyond the tool link have zero columns.
    """
    R_B, p_B = joint_poses(chain, q)
    k = chain.tool_index
    p_tip = p_B[k] + R_B[k] @ chain.p_tool
    J = np.zeros((6, chain.n))
    for i in range(k + 1):
        z_i = R_B[i] @ chain.axis[i]
        J[:3, i] = np.cross(z_i, p_tip - p_B[i])
        J[3:, i] = z_i
    return J


def point_jacobian(chain: Chain, q: FloatArray, link_index: int, p_B: FloatArray) -> FloatArray:
    """Linear Jacobian (3, n), m/rad, of a point ``p_B`` (base frame, m) fixed to moving link
    ``link_index``; joints after that link have zero columns."""
    R_B, p_joint = joint_poses(chain, q)
    J = np.zeros((3, chain.n))
    for i in range(link_index + 1):
        J[:, i] = np.cross(R_B[i] @ chain.axis[i], np.asarray(p_B, dtype=float) - p_joint[i])
    return J


def jacobian(chain: Chain, q: FloatArray) -> FloatArray:
    """Linear tool-point Jacobian in B, shape (3, n), m/rad."""
    return jacobian_full(chain, q)[:3]


def manipulability(J: FloatArray) -> float:
    """Yoshikawa's measure sqrt(det(J J^T)) of a (m, n) Jacobian, m >= 1."""
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


@dataclass(frozen=True)
class RateMapping:
    """Result of the coordinated-control mapping.

    Attributes
    ----------
    qd : (n,) array
        Joint rates, rad/s.
    manipulability : float
        sqrt(det(J J^T)) of the Jacobian used (m^k).
    damping : float
        Damping factor lambda applied (m), 0 far from singularities.
    limited : tuple of str
        Joints whose rate was zeroed because it drove them into a limit.
    """

    qd: FloatArray
    manipulability: float
    damping: float
    limited: tuple[str, ...]


def damped_pseudo_inverse(J: FloatArray, damping: float) -> FloatArray:
    """J^T (J J^T + lambda^2 I)^-1, the damped least-squares inverse of J."""
    m = J.shape[0]
    return J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(m), np.eye(m))


def tip_velocity_to_joint_rates(
    chain: Chain,
    q: FloatArray,
    v_tip: FloatArray,
    *,
    frame: str = "cabin",
    rows: tuple[int, ...] | None = None,
    w_threshold: float = 0.5,
    lambda_max: float = 0.5,
    limit_margin: float = 0.0,
) -> RateMapping:
    """Coordinated control: commanded tool velocity -> joint rates (inverse Jacobian).

    Parameters
    ----------
    chain : Chain
    q : (n,) array
        Joint angles, rad.
    v_tip : (k,) array
        Tool-point velocity, m/s, in ``frame``; the components selected by ``rows``.
    frame : {"cabin", "base"}
        ``"cabin"`` turns the command with the first (swing) joint: x forward along the
        boom plane, y left, z up, as the operator sees it from the seat.
    rows : tuple of int, optional
        Which Cartesian components (0 x, 1 y, 2 z) are commanded; default all three, or
        (0, 2) for a chain without a vertical swing axis.
    w_threshold : float
        Manipulability (m^k) below which damping starts, growing quadratically to
        ``lambda_max`` (m) at zero manipulability.
    limit_margin : float
        Joints within this distance (rad) of a limit and commanded towards it are held.

    Returns
    -------
    RateMapping
    """
    q = _as_q(chain, q)
    rows = rows if rows is not None else (0, 1, 2)
    v = np.asarray(v_tip, dtype=float)
    if v.shape != (len(rows),):
        raise ValueError(f"v_tip must have shape ({len(rows)},) for rows {rows}, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"v_tip must be finite, got {v.tolist()}")
    v_full = np.zeros(3)
    v_full[list(rows)] = v
    if frame == "cabin":
        R_B, _ = joint_poses(chain, q)
        R_C = R_B[0]
        v_B = R_C @ v_full
    elif frame == "base":
        v_B = v_full
    else:
        raise ValueError(f"frame must be 'cabin' or 'base', got {frame!r}")
    J = jacobian(chain, q)
    if frame == "cabin":
        J_rows = (R_B[0].T @ J)[list(rows)]
        target = (R_B[0].T @ v_B)[list(rows)]
    else:
        J_rows = J[list(rows)]
        target = v_B[list(rows)]
    w = manipulability(J_rows)
    lam = 0.0
    if w < w_threshold:
        lam = lambda_max * (1.0 - w / w_threshold) ** 2
    active = np.ones(chain.n, dtype=bool)
    limited: list[str] = []
    for _ in range(chain.n):
        J_a = J_rows[:, active]
        qd_a = damped_pseudo_inverse(J_a, lam) @ target
        qd = np.zeros(chain.n)
        qd[active] = qd_a
        bad = ((q <= chain.lower + limit_margin) & (qd < 0.0)) | (
            (q >= chain.upper - limit_margin) & (qd > 0.0)
        )
        if not bad.any():
            break
        active &= ~bad
        limited.extend(chain.joint_names[i] for i in np.flatnonzero(bad))
        if not active.any():
            qd = np.zeros(chain.n)
            break
    return RateMapping(qd=qd, manipulability=w, damping=lam, limited=tuple(limited))
