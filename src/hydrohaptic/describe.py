"""A machine's description summarised as plain data (``hydrohaptic info``).

>>> import hydrohaptic as hh
>>> from hydrohaptic.describe import machine_info
>>> machine_info(hh.load_machine("excavator-20t"))["joints"][1]["name"]
'boom'
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydrohaptic.envelope import envelope
from hydrohaptic.machine import Machine


def machine_info(m: Machine) -> dict[str, Any]:
    """Summary of a machine as a JSON-ready dict (joints, links, cylinders, envelope).

    What ``hydrohaptic info --json`` prints and the demo report tabulates.

    Parameters
    ----------
    m : Machine
        The machine.

    Returns
    -------
    dict
        ``name``, ``title``, ``file``, ``operating_mass_kg``, ``gravity_m_s2``, ``joints``
        (limits in rad and deg), ``links`` (mass in kg, centre of mass in m), ``cylinders``
        (bore, rod and stroke in m, areas in m^2, lengths at the joint limits and range of
        moment arms in m, force at the working pressure in N), ``supply`` (Pa),
        ``planar_joints``, ``envelope_m`` (:func:`hydrohaptic.envelope.envelope`) and
        ``sources``.
    """
    links = []
    for link in m.spec.links:
        links.append({"name": link.name, "joint": link.joint.name, "type": link.joint.type,
                      "mass_kg": link.mass, "com_m": list(link.com), "source": link.source})
    joints = [
        {"name": n, "lower_rad": float(lo), "upper_rad": float(hi),
         "lower_deg": float(np.degrees(lo)), "upper_deg": float(np.degrees(hi))}
        for n, lo, hi in zip(m.joint_names, m.lower, m.upper, strict=True)
    ]
    cylinders = []
    for name, geo in m.cylinders.items():
        lo = float(m.lower[geo.joint_index])
        hi = float(m.upper[geo.joint_index])
        arms = [abs(geo.moment_arm(float(q))) for q in np.linspace(lo, hi, 41)]
        cylinders.append({
            "name": name, "joint": geo.spec.joint, "count": geo.spec.count,
            "bore_m": geo.spec.bore, "rod_m": geo.spec.rod, "stroke_m": geo.spec.stroke,
            "area_head_m2": geo.area_head, "area_rod_m2": geo.area_rod,
            "length_at_limits_m": [geo.length(lo), geo.length(hi)],
            "moment_arm_range_m": [min(arms), max(arms)],
            "force_at_working_pressure_N": m.spec.supply.p_working * geo.area_head,
            "linkage": geo.linkage is not None,
        })
    return {
        "name": m.name,
        "title": m.spec.title,
        "file": str(m.path) if m.path else None,
        "operating_mass_kg": m.spec.operating_mass,
        "gravity_m_s2": m.spec.gravity,
        "joints": joints,
        "links": links,
        "cylinders": cylinders,
        "supply": {"p_working_Pa": m.spec.supply.p_working,
                   "p_relief_Pa": m.spec.supply.p_relief},
        "planar_joints": list(m.spec.planar_joints),
        "envelope_m": envelope(m).as_dict(),
        "sources": dict(m.spec.sources),
    }
