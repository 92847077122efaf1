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
* the environment in series with the machine's own stiffness at the tool.

The 1-D model's machine is a rigid position source, but a hydraulic arm is not: with its
valves closed, its oil columns are springs. So the environment the model sees is the
environment's spring in series with the machine's spring at the tool along the task axis.
:func:`tool_compliance` computes that spring from the oil columns' stiffness on each joint
(:func:`hydrohaptic.hydraulics.joint_oil_stiffness`) through the tool point's Jacobian:
``C = J K_q^-1 J^T``. On excavator-20t at its working pose it is 3.7e5 N/m vertically.
The plant, loaded with 10 and 20 kN at the tool with its valves neutral, gives 3.0-3.4e5 N/m
after 1.5 s (tests/analysis/test_machine_loop.py; ``bench/force_task_block.py --only
stiffness``).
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

#: The 1-D model's gain names per scheme, from the scheme registry's names
#: (``None``: the same name).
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
        :class:`~hydrohaptic.sim.environments.EnvironmentSpec`); ``block``: rigid.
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
        ``K_env_N_m`` (the environment's own, ``inf`` for the block), ``K_e_N_m`` (the two
        in series), ``delay_s``, ``tau_s``, ``pose_rad``, ``subject``, ``env``.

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
    spec = EnvironmentSpec(name=env)
    if env == "wall":
        K_env, m_l, B_e = float(spec.K_e), float(spec.m_l), float(spec.B_e)
    else:  # rigid: no mass of its own moves; the 1-D model needs m_l > 0
        K_env, m_l, B_e = math.inf, 1.0e-6, 0.0
    K_e = 1.0 / (1.0 / K_env + 1.0 / K_machine)
    h = machine.spec.hydraulics
    gains = {name: float(DEFAULTS[src]) for name, src in _GAINS[scheme].items()}
    params = OneDimParams(
        m_m=FLOTOR_MASS, B_c=float(master_damping), K_c=float(DEFAULTS["K_nom"]),
        K_h=float(hand.K_h), B_h=float(hand.B_h), m_h=float(hand.m_h),
        m_l=m_l, B_e=B_e, K_e=K_e, machine="first", tau=float(h.spool_time_constant),
        delay=float(h.transport_delay)).with_(**gains)
    derived: dict[str, Any] = {
        "machine": machine.name, "env": env, "subject": subject,
        "pose_rad": pose.tolist(), "K_machine_N_m": K_machine, "K_env_N_m": K_env,
        "K_e_N_m": K_e, "delay_s": params.delay, "tau_s": params.tau,
        "gains": gains,
    }
    return params, derived
