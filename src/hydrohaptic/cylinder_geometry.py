"""Cylinder geometry: joint angle <-> cylinder length, and the moment arm dl/dq.

A cylinder joins a base pin on one link to a rod pin on the next. Direct cylinders (boom,
stick) have the rod pin on the driven link; the bucket cylinder drives the rocker of a
four-bar linkage (stick = ground link, rocker = side link, coupler = H-link, bucket), so
its length depends on the bucket angle through the linkage closure.

Everything is computed in the frame of the driven joint's parent link (``P``), in which
both pins of the cylinder stay put except the one carried by the joint. The force balance
is virtual work: a cylinder pushing with force ``F`` (N, positive extends) gives the joint
torque ``tau = F dl/dq``.

Example
-------
>>> import hydrohaptic as hh
>>> m = hh.load_machine("excavator-20t")
>>> geo = m.cylinders["boom"]
>>> l, arm = geo.length_and_arm(0.3)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hydrohaptic.chain import Chain, FloatArray, axis_angle_matrix
from hydrohaptic.machines.schema import CylinderSpec, LinkageSpec, MachineSpec


class LinkageError(ValueError):
    """The four-bar linkage cannot close at the requested angle."""


@dataclass(frozen=True)
class FourBar:
    """Four-bar linkage in the frame P of the driven joint's parent (the stick).

    Attributes
    ----------
    p_A_P : (3,) array
        Rocker pivot on the ground link, m.
    p_B_P : (3,) array
        Driven joint origin (bucket pivot), m.
    R_B_P : (3, 3) array
        Orientation of the driven joint frame at zero angle in P.
    axis_P : (3,) array
        Driven joint axis in P.
    p_D_child : (3,) array
        Coupler pin on the driven link, in its frame, m.
    rocker_length, coupler_length : float
        m.
    branch : int
        +1 or -1, the assembly mode.
    """

    p_A_P: FloatArray
    p_B_P: FloatArray
    R_B_P: FloatArray
    axis_P: FloatArray
    p_D_child: FloatArray
    rocker_length: float
    coupler_length: float
    branch: int

    def coupler_pin(self, q: float) -> tuple[FloatArray, FloatArray]:
        """Coupler pin D in P and its rate dD/dq (m, m/rad) at driven angle q (rad)."""
        R = self.R_B_P @ axis_angle_matrix(self.R_B_P.T @ self.axis_P, q)
        D = self.p_B_P + R @ self.p_D_child
        return D, np.cross(self.axis_P, D - self.p_B_P)

    def solve(self, q: float) -> tuple[FloatArray, FloatArray]:
        """Rocker tip C in P and dC/dq (m, m/rad) at driven angle q (rad).

        C is the intersection of the circle about A (rocker) with the circle about D
        (coupler), in the plane normal to the joint axis; its rate follows from
        differentiating both constraints: (C - A).dC = 0, (C - D).(dC - dD) = 0.

        Raises
        ------
        LinkageError
            If the circles do not meet (the linkage is torn apart at this angle).
        """
        D, dD = self.coupler_pin(q)
        n = self.axis_P
        d = D - self.p_A_P
        d = d - n * float(n @ d)
        dist = float(np.linalg.norm(d))
        Lr, Lc = self.rocker_length, self.coupler_length
        if dist < 1e-12:
            raise LinkageError(f"four-bar degenerate at q={q:.6g} rad (D on the rocker pivot)")
        a = (Lr**2 - Lc**2 + dist**2) / (2.0 * dist)
        h2 = Lr**2 - a**2
        if h2 < 0.0:
            raise LinkageError(
                f"four-bar cannot close at q={q:.6g} rad: pivot-to-pin distance {dist:.4f} m, "
                f"rocker {Lr:.4f} m, coupler {Lc:.4f} m"
            )
        e = d / dist
        e_perp = np.cross(n, e)
        C = self.p_A_P + a * e + self.branch * math.sqrt(h2) * e_perp
        # In-plane basis for the 2x2 solve of dC.
        u1, u2 = e, e_perp
        rA = C - self.p_A_P
        rD = C - D
        M = np.array([[rA @ u1, rA @ u2], [rD @ u1, rD @ u2]])
        rhs = np.array([0.0, float(rD @ dD)])
        if abs(np.linalg.det(M)) < 1e-14:
            raise LinkageError(f"four-bar at a dead point at q={q:.6g} rad")
        x = np.linalg.solve(M, rhs)
        dC = x[0] * u1 + x[1] * u2
        return C, dC


    def angles(self, q: float) -> tuple[float, float]:
        """Rocker angle (from the ground link's x axis) and coupler angle (from the rocker),
        rad, about the driven joint's axis, at driven angle q (rad): the joint positions
        of the linkage bodies in the MJCF export."""
        C, _ = self.solve(q)
        D, _ = self.coupler_pin(q)
        phi_r = _angle_about(self.axis_P, np.array([1.0, 0.0, 0.0]), C - self.p_A_P)
        phi_c = _angle_about(self.axis_P, np.array([1.0, 0.0, 0.0]), D - C)
        return phi_r, float(np.arctan2(np.sin(phi_c - phi_r), np.cos(phi_c - phi_r)))


def _angle_about(n: FloatArray, ref: FloatArray, v: FloatArray) -> float:
    """Signed angle (rad) from ``ref`` to ``v`` about the unit axis ``n``."""
    return float(np.arctan2(np.cross(ref, v) @ n, ref @ v))


@dataclass(frozen=True)
class CylinderGeometry:
    """Pin geometry of one cylinder in the frame P of its joint's parent link.

    Attributes
    ----------
    spec : CylinderSpec
    joint_index : int
        Index of the driven joint in the chain.
    p_base_P : (3,) array
        Base pin in P, m (fixed).
    p_rod_child : (3,) array
        Rod pin in the driven link frame (direct cylinders), m.
    p_joint_P, R_joint_P, axis_P : arrays
        Driven joint origin, zero-angle orientation and axis in P.
    linkage : FourBar or None
        Set when the rod pin is the rocker tip of a four-bar.
    """

    spec: CylinderSpec
    joint_index: int
    p_base_P: FloatArray
    p_rod_child: FloatArray
    p_joint_P: FloatArray
    R_joint_P: FloatArray
    axis_P: FloatArray
    linkage: FourBar | None

    @property
    def area_head(self) -> float:
        """Piston area on the head (cap) side of all parallel cylinders, m^2."""
        return self.spec.count * math.pi * self.spec.bore**2 / 4.0

    @property
    def area_rod(self) -> float:
        """Annulus area on the rod side of all parallel cylinders, m^2."""
        return self.spec.count * math.pi * (self.spec.bore**2 - self.spec.rod**2) / 4.0

    @property
    def length_min(self) -> float:
        """Pin-to-pin length fully retracted, m."""
        return self.spec.retracted_length

    @property
    def length_max(self) -> float:
        """Pin-to-pin length fully extended, m."""
        return self.spec.retracted_length + self.spec.stroke

    def rod_pin(self, q: float) -> tuple[FloatArray, FloatArray]:
        """Rod pin position in P and its rate d/dq (m, m/rad) at joint angle q (rad)."""
        if self.linkage is not None:
            return self.linkage.solve(q)
        R = self.R_joint_P @ axis_angle_matrix(self.R_joint_P.T @ self.axis_P, q)
        p = self.p_joint_P + R @ self.p_rod_child
        return p, np.cross(self.axis_P, p - self.p_joint_P)

    def length_and_arm(self, q: float) -> tuple[float, float]:
        """Pin-to-pin length l (m) and moment arm dl/dq (m/rad) at joint angle q (rad)."""
        p, dp = self.rod_pin(q)
        d = p - self.p_base_P
        length = float(np.linalg.norm(d))
        return length, float(d @ dp) / length

    def length(self, q: float) -> float:
        """Pin-to-pin length, m."""
        return self.length_and_arm(q)[0]

    def moment_arm(self, q: float) -> float:
        """dl/dq, m/rad: joint torque per newton of cylinder force."""
        return self.length_and_arm(q)[1]

    def angle_of_length(self, length: float, q_lo: float, q_hi: float) -> float:
        """Joint angle (rad) within [q_lo, q_hi] giving the pin-to-pin ``length`` (m).

        Uses bisection (length is monotonic in the angle over a valid joint range).

        Raises
        ------
        ValueError
            If ``length`` is outside the lengths reached on [q_lo, q_hi].
        """
        l_lo, l_hi = self.length(q_lo), self.length(q_hi)
        if not min(l_lo, l_hi) <= length <= max(l_lo, l_hi):
            raise ValueError(
                f"length {length:.4f} m outside [{min(l_lo, l_hi):.4f}, {max(l_lo, l_hi):.4f}]"
                f" m reached by joint {self.spec.joint!r} on [{q_lo:.4f}, {q_hi:.4f}] rad"
            )
        a, b = q_lo, q_hi
        f_a = l_lo - length
        for _ in range(200):
            mid = 0.5 * (a + b)
            f_m = self.length(mid) - length
            if (f_m > 0) == (f_a > 0):
                a, f_a = mid, f_m
            else:
                b = mid
            if b - a < 1e-13:
                break
        return 0.5 * (a + b)


def _pose_in_parent(
    spec: MachineSpec, chain: Chain, link: str, parent_index: int
) -> tuple[FloatArray, FloatArray]:
    """Pose of a link frame (fixed offsets only) in the frame of moving link parent_index.

    The link must be the parent moving link itself or a fixed link carried by it.
    """
    if chain.link_names[parent_index] == link:
        return np.eye(3), np.zeros(3)
    for name, k, R_f, p_f in chain.fixed_links:
        if name == link and k == parent_index:
            return R_f, p_f
    raise ValueError(
        f"pin on link {link!r} is not fixed to {chain.link_names[parent_index]!r}, "
        "the parent of the cylinder's joint"
    )


def build_cylinders(spec: MachineSpec, chain: Chain) -> dict[str, CylinderGeometry]:
    """Geometry of every cylinder of the machine, keyed by cylinder name."""
    out: dict[str, CylinderGeometry] = {}
    for ci, cyl in enumerate(spec.cylinders):
        j = chain.joint_names.index(cyl.joint)
        if j == 0:
            raise ValueError(f"cylinders[{ci}] drives the first joint: it needs a parent link")
        parent = j - 1
        R_b, p_b = _pose_in_parent(spec, chain, cyl.base.link, parent)
        p_base_P = p_b + R_b @ np.asarray(cyl.base.xyz, dtype=float)
        R_j = chain.R_origin[j]
        p_j = chain.p_origin[j]
        axis_P = R_j @ chain.axis[j]
        linkage = None
        p_rod_child = np.zeros(3)
        if cyl.rod_end.link == "linkage":
            lk: LinkageSpec = spec.linkage  # type: ignore[assignment]
            linkage = FourBar(
                p_A_P=np.asarray(lk.rocker_pivot_xyz, dtype=float),
                p_B_P=p_j,
                R_B_P=R_j,
                axis_P=axis_P,
                p_D_child=np.asarray(lk.coupler_pin_xyz, dtype=float),
                rocker_length=lk.rocker_length,
                coupler_length=lk.coupler_length,
                branch=lk.branch,
            )
        else:
            if cyl.rod_end.link != chain.link_names[j]:
                raise ValueError(
                    f"cylinders[{ci}].rod_end.link must be {chain.link_names[j]!r} "
                    f"(the link of joint {cyl.joint!r}) or 'linkage', got {cyl.rod_end.link!r}"
                )
            p_rod_child = np.asarray(cyl.rod_end.xyz, dtype=float)
        out[cyl.name] = CylinderGeometry(
            spec=cyl,
            joint_index=j,
            p_base_P=p_base_P,
            p_rod_child=p_rod_child,
            p_joint_P=p_j,
            R_joint_P=R_j,
            axis_P=axis_P,
            linkage=linkage,
        )
    return out
