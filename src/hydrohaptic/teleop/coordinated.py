"""Coordinated control: cabin-frame tip velocity -> joint rates -> valve commands.

Seed 000 (section 2) lets the operator command the endpoint in the frame of their view
and maps it to the joints with the inverse Jacobian. The chain of one machine-side step:

1. tip velocity in the cabin frame, clipped to ``v_tip_max`` (m/s);
2. joint rates by the damped inverse Jacobian of
   :func:`hydrohaptic.kinematics.tip_velocity_to_joint_rates` (manipulability-scheduled
   damping near singular poses; joints commanded into a limit within ``limit_margin``
   are held and the others take over);
3. a uniform slow-down factor ``scale <= 1`` so that no joint exceeds its rated velocity
   (from the machine description) and no valve needs more than full stroke: the whole
   motion slows down along the commanded direction instead of bending it;
4. cylinder rates dl/dt = (dl/dq) qd (:meth:`Machine.cylinder_rates`);
5. valve commands by the inverse flow model :func:`hydrohaptic.teleop.flow.valve_command`.

A joint without a cylinder (the swing, driven by a hydraulic motor) gets a command
proportional to its rate, u = qd / qd_max, until the hydraulics model gives the motor
displacement. Non-finite q or velocity gives all-zero commands (valves closed) and is
counted in :attr:`CoordinatedController.rejected`.

This step uses numpy through the kinematics module (about 0.3-0.5 ms here): it is the
machine-side controller (100-1000 Hz), not the 1 kHz master-side step.

Example
-------
>>> import numpy as np, hydrohaptic as hh
>>> ctl = CoordinatedController(hh.load_machine("excavator-20t"))
>>> out = ctl.step(np.array([0.0, 0.3, -1.5, -1.0]), [0.2, 0.0, 0.0])
>>> sorted(out.u)
['boom', 'bucket', 'stick', 'swing']
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hydrohaptic.teleop.flow import (
    ValveParams,
    default_valves,
    flow_ratio,
    joint_velocity_limits,
    valve_command,
)

if TYPE_CHECKING:
    from hydrohaptic.machine import Machine


@dataclass(frozen=True)
class CoordinatedOutput:
    """One step of coordinated control.

    Attributes
    ----------
    u : dict of str to float
        Valve command per cylinder, and per cylinder-less joint, in [−1, 1].
    qd : list of float
        Joint rates commanded after scaling, rad/s, chain order.
    v_cyl : dict of str to float
        Cylinder extension rates, m/s.
    scale : float
        Uniform slow-down applied (1: none).
    manipulability : float
        Of the Jacobian rows used.
    damping : float
        Damped-least-squares factor used, m.
    limited : tuple of str
        Joints held at a limit.
    rejected : bool
        True when the input was not finite (all commands 0).
    """

    u: dict[str, float]
    qd: list[float]
    v_cyl: dict[str, float]
    scale: float
    manipulability: float
    damping: float
    limited: tuple[str, ...]
    rejected: bool


def tip_servo(
    p_ref: Sequence[float], p: Sequence[float], K_p: float, v_max: float
) -> list[float]:
    """Tip velocity of a position servo: K_p (p_ref − p), clipped in norm to v_max (m/s).

    Used to run position schemes through coordinated (rate) control.
    """
    v = [K_p * (a - b) for a, b in zip(p_ref, p, strict=True)]
    norm = math.sqrt(sum(c * c for c in v))
    if norm > v_max:
        v = [c * v_max / norm for c in v]
    return v


class CoordinatedController:
    """Machine-side coordinated control of one machine.

    Parameters
    ----------
    machine : Machine
    valves : dict of str to ValveParams, optional
        Per cylinder; default :func:`~hydrohaptic.teleop.flow.default_valves`.
    rows : tuple of int
        Commanded cabin components (0 x forward, 1 y left, 2 z up).
    frame : {"cabin", "base"}
        Frame of the commanded tip velocity.
    v_tip_max : float
        Tip speed clip, m/s.
    limit_margin : float
        Joint-limit holding margin, rad.
    kinematics : object, optional
        Provider of ``tip_velocity_to_joint_rates(q, v, frame=, rows=, limit_margin=)`` and
        ``cylinder_rates(q, qd)`` with the :class:`~hydrohaptic.machine.Machine` signatures
        (default the machine itself). A faster, verified backend can be plugged in here,
        e.g. :class:`hydrohaptic.closedloop.FastKinematics` (pinocchio Jacobian, tabulated
        moment arms).
    """

    def __init__(
        self,
        machine: Machine,
        valves: dict[str, ValveParams] | None = None,
        *,
        rows: tuple[int, ...] = (0, 1, 2),
        frame: str = "cabin",
        v_tip_max: float = 1.0,
        limit_margin: float = 0.02,
        kinematics: Any = None,
    ) -> None:
        self.machine = machine
        self.kinematics = machine if kinematics is None else kinematics
        self.valves = default_valves(machine) if valves is None else dict(valves)
        missing = set(machine.cylinders) - set(self.valves)
        if missing:
            raise ValueError(f"no valve parameters for cylinders {sorted(missing)}")
        self.rows = rows
        self.frame = frame
        self.v_tip_max = float(v_tip_max)
        self.limit_margin = float(limit_margin)
        self.qd_max = joint_velocity_limits(machine)
        by_joint = {g.joint_index for g in machine.cylinders.values()}
        self.motor_joints = tuple(j for j in range(machine.n) if j not in by_joint)
        self.rejected = 0

    def neutral(self) -> CoordinatedOutput:
        """All valves closed."""
        u = {k: 0.0 for k in self.machine.cylinders}
        for j in self.motor_joints:
            u[self.machine.joint_names[j]] = 0.0
        return CoordinatedOutput(u, [0.0] * self.machine.n, dict.fromkeys(u, 0.0), 0.0,
                                 0.0, 0.0, (), True)

    def step(
        self,
        q: Sequence[float],
        v_tip: Sequence[float],
        dp: dict[str, float] | None = None,
    ) -> CoordinatedOutput:
        """Valve commands for a commanded tip velocity.

        Parameters
        ----------
        q : sequence of float
            Joint angles, rad.
        v_tip : sequence of float
            Tip velocity in ``frame``, m/s: either the 3 components x/y/z or the
            ``rows`` components only.
        dp : dict of str to float, optional
            Measured pressure drop across each metering edge, Pa (load compensation);
            default each valve's nominal.
        """
        m = self.machine
        qa = np.asarray(q, dtype=float)
        v = [float(c) for c in v_tip]
        if len(v) == 3 and len(self.rows) != 3:
            v = [v[r] for r in self.rows]
        if qa.shape != (m.n,) or len(v) != len(self.rows):
            raise ValueError(f"need q of shape ({m.n},) and v_tip of {len(self.rows)} or 3 "
                             f"components, got {qa.shape}, {len(v_tip)}")
        if not (np.all(np.isfinite(qa)) and all(math.isfinite(c) for c in v)) or (
                dp is not None and not all(math.isfinite(x) for x in dp.values())):
            self.rejected += 1
            return self.neutral()
        norm = math.sqrt(sum(c * c for c in v))
        if norm > self.v_tip_max:
            v = [c * self.v_tip_max / norm for c in v]
        kin = self.kinematics
        rm = kin.tip_velocity_to_joint_rates(qa, np.array(v), frame=self.frame,
                                             rows=self.rows, limit_margin=self.limit_margin)
        qd = [float(x) for x in rm.qd]
        scale = 1.0
        for j, w in enumerate(qd):
            if abs(w) * scale > self.qd_max[j]:
                scale = self.qd_max[j] / abs(w)
        v_cyl = kin.cylinder_rates(qa, np.array(qd))
        for name, vc in v_cyl.items():
            geo = m.cylinders[name]
            need = flow_ratio(vc, geo.area_head, geo.area_rod, self.valves[name],
                              None if dp is None else dp.get(name)) * scale
            if need > 1.0:
                scale /= need
        qd = [w * scale for w in qd]
        v_cyl = {k: vc * scale for k, vc in v_cyl.items()}
        u: dict[str, float] = {}
        for name, vc in v_cyl.items():
            geo = m.cylinders[name]
            u[name] = valve_command(vc, geo.area_head, geo.area_rod, self.valves[name],
                                    None if dp is None else dp.get(name))
        for j in self.motor_joints:
            u[m.joint_names[j]] = max(-1.0, min(1.0, qd[j] / self.qd_max[j]))
        return CoordinatedOutput(u, qd, v_cyl, scale, rm.manipulability, rm.damping,
                                 rm.limited, False)
