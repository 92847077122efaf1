"""Seed 000's 1-D loop with a machine's own parameters: what the simulated closed loop runs.

:class:`~hydrohaptic.onedim.OneDimParams` defaults are seed 000's illustrative values (a
1e5 N/m environment, a 300 N/m hand, a 0.4 s machine lag). :func:`closed_loop_params`
fills them from what ``hydrohaptic simulate MACHINE --scheme S --operator force-target
--env E`` runs instead:

* the scheme's gains (:data:`hydrohaptic.teleop.registry.DEFAULTS`, with
  ``K_for_d`` / ``tau_d`` as the 1-D model's ``K_for`` / ``tau_f`` for rate-derivative);
* the maglev handle: its flotor mass, the loop's rendered damping, ``K_nom`` as its spring;
* the subject's passive hand (:mod:`hydrohaptic.operator.subjects`);
* the machine's lag as its description splits it: the valve's transport delay, then a
  first-order lag of the spool's time constant;
* the environment behind the machine's own compliance at the tool (``C_s``).

The 1-D model's machine is a rigid position source, but a hydraulic arm is not: with its
valves closed, its oil columns are springs. The valve sets where the cylinders would be
(the integral of its flow); the oil columns sit between that position and the tool, and
the force the station feeds back is the oil columns' (the chamber pressures). So the model
takes the machine's compliance at the tool, ``C_s`` (:class:`~hydrohaptic.onedim.OneDimParams`),
in series between its position source and the load: ``f_e = E / (1 + C_s E) x_e``.
:func:`tool_compliance` computes it from the oil columns' stiffness on each joint
(:func:`hydrohaptic.hydraulics.joint_oil_stiffness`) through the tool point's Jacobian:
``C = J K_q^-1 J^T``. On excavator-20t at its working pose it is 5.0e5 N/m vertically; the
plant, valves neutral, under a vertical load ramped in over 1 s, gives the same within 5 %
(tests/analysis/test_machine_loop.py; ``bench/force_task_block.py --only stiffness``).

The load behind that spring is what moves with the tool: on the wall the plate (its m_l,
B_e, K_e) and the arm's own mass at the tool: the effective mass of the oil-column mode
that moves the tool most along the axis, :func:`tool_mode` (on excavator-20t 2.2 t, a
2.4 Hz mode with 99 % of the vertical compliance; the plant's first period after a 2 kN
step load is 0.44 s, 2.3 Hz). The rigid block
holds the tool, so the arm's mass does not move and the environment is the machine's
spring alone (``K_e = 1 / C``, ``m_l`` 1e-6 kg, ``B_e`` 0, ``C_s`` 0).

The machine's lag splits as its description says: the valve's transport delay, then the
spool's first-order lag; the oil column's share of the 0.4 s (``1 / omega_h`` in
:func:`hydrohaptic.hydraulics.predicted_lag`) is the spring and the arm's mass above, not
a further lag.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hydrohaptic.chain import FloatArray
from hydrohaptic.hydraulics import HydraulicSystem, joint_oil_stiffness
from hydrohaptic.machine import Machine
from hydrohaptic.onedim import OneDimParams

#: Environments with a 1-D law: ``wall`` (a plate on a spring, seed 000's environment)
#: and ``block`` (rigid: the machine's own stiffness is all the model sees).
ENVIRONMENTS = ("wall", "block")

#: The closed loop's rendered damping of the maglev handle, N s/m
#: (``hydrohaptic.closedloop.LOOP_OPTIONS["master_damping"]``; a test holds them equal).
MASTER_DAMPING = 5.0

#: The 1-D model's gains per scheme: its name -> the scheme registry's name.
_GAINS: dict[str, dict[str, str]] = {
    "position-force": {"K_pos": "K_pos", "K_for": "K_for"},
    "rate-force": {"K_vel": "K_vel", "K_for": "K_for"},
    "rate-derivative": {"K_vel": "K_vel", "K_for": "K_for_d", "tau_f": "tau_d"},
    "rate-stiffness": {"K_vel": "K_vel", "K_r": "K_r", "K_max": "K_max", "x_db": "x_db"},
}


def joint_stiffness(machine: Machine, q: FloatArray) -> FloatArray:
    """Stiffness of the oil columns on each joint at pose ``q``, valves closed, N m/rad
    ((n,): 0 for a joint without an actuator)."""
    hyd = HydraulicSystem.from_machine(machine)
    q = np.asarray(q, dtype=float)
    k = np.zeros(machine.n)
    for i in range(len(hyd.names)):
        k[int(hyd.joint_index[i])] += joint_oil_stiffness(machine, hyd, i, q)
    return k


def tool_compliance(machine: Machine, q: FloatArray) -> FloatArray:
    """Compliance of the tool point at pose ``q`` (base frame, (3, 3), m/N), valves closed:
    ``J K_q^-1 J^T`` over the actuated joints (:func:`joint_stiffness`; the links rigid)."""
    q = np.asarray(q, dtype=float)
    k = joint_stiffness(machine, q)
    act = np.flatnonzero(k > 0.0)
    J = machine.jacobian(q)[:, act]
    return np.asarray(J @ np.diag(1.0 / k[act]) @ J.T, dtype=float)


def tool_mode(machine: Machine, q: FloatArray, axis: int = 2) -> tuple[float, float]:
    """The arm's oil-column mode that moves the tool point most along base axis ``axis``
    at pose ``q``, valves closed: its frequency (rad/s) and its effective mass at the tool
    (kg).

    The modes of ``M(q) q'' + K_q q = 0`` over the actuated joints (the rigid-body mass
    matrix, :func:`joint_stiffness`; joints without an actuator held); with ``phi`` a mode
    normalised to unit modal mass, its share of the tool's static compliance along the
    axis is ``(J phi)^2 / omega^2`` and its mass at the tool ``1 / (J phi)^2``.
    """
    import scipy.linalg

    q = np.asarray(q, dtype=float)
    k = joint_stiffness(machine, q)
    act = np.flatnonzero(k > 0.0)
    M = machine.mass_matrix(q)[np.ix_(act, act)]
    w2, V = scipy.linalg.eigh(np.diag(k[act]), M)
    phi = (machine.jacobian(q)[:, act] @ V)[axis]
    i = int(np.argmax(phi**2 / w2))
    return float(math.sqrt(w2[i])), float(1.0 / phi[i] ** 2)


def tool_stiffness(machine: Machine, q: FloatArray, axis: int = 2) -> float:
    """The tool point's stiffness along base axis ``axis`` at pose ``q`` (N/m), the other
    directions free: ``1 / C[axis, axis]`` of :func:`tool_compliance`."""
    c = float(tool_compliance(machine, q)[axis, axis])
    return math.inf if c <= 0.0 else 1.0 / c


def closed_loop_params(machine: Machine, scheme: str, env: str = "wall", *,
                       subject: str = "nominal", q: FloatArray | None = None,
                       master_damping: float = MASTER_DAMPING
                       ) -> tuple[OneDimParams, dict[str, Any]]:
    """The 1-D loop of the closed loop's force task on ``machine`` (see the module notes).

    Parameters
    ----------
    machine : Machine
    scheme : str
        A scheme with a 1-D model: position-force, rate-force, rate-derivative or
        rate-stiffness.
    env : {"wall", "block"}
        ``wall``: the default plate (m_l, B_e, K_e of
        :class:`~hydrohaptic.sim.environments.EnvironmentSpec`) with the arm's mass at the
        tool, behind the machine's compliance ``C_s``; ``block``: rigid, so the machine's
        spring alone.
    subject : str
        The simulated subject whose hand holds the handle.
    q : (n,) array, optional
        Pose for the machine's stiffness, rad (default: the plant's working pose).
    master_damping : float
        The handle's rendered damping, N s/m.

    Returns
    -------
    params : OneDimParams
    derived : dict
        Where each value came from: ``K_machine_N_m`` (the tool's vertical stiffness),
        ``m_arm_kg`` and ``f_arm_Hz`` (the arm's mode at the tool: its mass, its
        frequency), ``K_env_N_m`` (the environment's own,
        None for the block), ``K_static_N_m`` (the two springs in series: the force per
        metre of the source's travel at rest), ``delay_s``, ``tau_s``, ``pose_rad``,
        ``subject``, ``env``.

    Raises
    ------
    ValueError
        An unknown scheme or one without a 1-D model, an unknown environment or subject.
    """
    from hydrohaptic.master.maglev import FLOTOR_MASS
    from hydrohaptic.operator.subjects import subject as get_subject
    from hydrohaptic.sim.environments import EnvironmentSpec
    from hydrohaptic.sim.working_pose import working_pose
    from hydrohaptic.teleop.registry import DEFAULTS

    if scheme not in _GAINS:
        raise ValueError(f"scheme: {scheme!r} has no 1-D model here; one of "
                         f"{', '.join(sorted(_GAINS))}")
    if env not in ENVIRONMENTS:
        raise ValueError(f"env: {env!r} has no 1-D law; one of {', '.join(ENVIRONMENTS)}")
    if not (math.isfinite(master_damping) and master_damping >= 0.0):
        raise ValueError(f"master_damping: must be finite and >= 0 N s/m, got "
                         f"{master_damping!r}")
    try:
        hand = get_subject(subject).hand
    except KeyError as exc:
        raise ValueError(f"subject: {exc.args[0]}") from None
    pose = np.asarray(working_pose(machine) if q is None else q, dtype=float)
    if pose.shape != (machine.n,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"q: must be {machine.n} finite angles (rad), got {q!r}")
    K_machine = tool_stiffness(machine, pose, axis=2)
    w_arm, m_arm = tool_mode(machine, pose, axis=2)
    spec = EnvironmentSpec(name=env)
    if env == "wall":  # the plate and the arm's mass behind the oil columns
        K_env: float | None = float(spec.K_e)
        K_e, m_l, B_e, C_s = float(spec.K_e), float(spec.m_l) + m_arm, float(spec.B_e), \
            1.0 / K_machine
        K_static = 1.0 / (1.0 / float(spec.K_e) + 1.0 / K_machine)
    else:  # rigid: the tool is held, nothing behind the oil columns moves (m_l > 0 needed)
        K_env = None
        K_e, m_l, B_e, C_s = K_machine, 1.0e-6, 0.0, 0.0
        K_static = K_machine
    h = machine.spec.hydraulics
    gains = {name: float(DEFAULTS[src]) for name, src in _GAINS[scheme].items()}
    params = OneDimParams(
        m_m=FLOTOR_MASS, B_c=float(master_damping), K_c=float(DEFAULTS["K_nom"]),
        K_h=float(hand.K_h), B_h=float(hand.B_h), m_h=float(hand.m_h),
        m_l=m_l, B_e=B_e, K_e=K_e, C_s=C_s, machine="first", tau=float(h.spool_time_constant),
        delay=float(h.transport_delay)).with_(**gains)
    derived: dict[str, Any] = {
        "machine": machine.name, "env": env, "subject": subject,
        "pose_rad": pose.tolist(), "K_machine_N_m": K_machine, "m_arm_kg": m_arm,
        "f_arm_Hz": w_arm / (2.0 * math.pi),
        "K_env_N_m": K_env, "K_static_N_m": K_static, "delay_s": params.delay, "tau_s": params.tau,
        "gains": gains,
    }
    return params, derived
