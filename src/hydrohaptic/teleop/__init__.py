"""Teleoperation schemes (seed 000 section 3) and coordinated control (section 2).

- :func:`make_scheme`, :data:`SCHEME_NAMES`, :func:`available_schemes`: the named schemes
  ``position-force``, ``rate-none``, ``rate-force``, ``rate-derivative``,
  ``rate-stiffness``, ``position-impedance``.
- :class:`SchemeSpec` (with :class:`Gain`, :class:`Cue`, :class:`OneDimLaw`,
  :class:`LinearModel`): a scheme as one object; :func:`register_scheme`,
  :func:`scheme_spec`, :func:`schemes`: the registry every command iterates (entry-point
  group ``hydrohaptic.schemes`` for schemes of other distributions).
- :class:`Scheme`, :class:`SchemeOutput`: command law + feedback law + axis map.
- command laws :class:`PositionCommand` (indexing/clutch), :class:`RateCommand`
  (deadband, eq. 3.17); feedback laws :class:`NoFeedback`, :class:`DirectForce`,
  :class:`ForceDerivative`, :class:`StiffnessFeedback`, :class:`ImpedanceMatching`
  (eq. 3.6, :func:`impedance_match`).
- :class:`AxisMap`: master axes <-> cabin frame.
- :class:`PassivityController`: time-domain passivity observer/controller at a port
  (Ryu & Hannaford), the ``passivity=True`` option of every scheme.
- :class:`CoordinatedController`: tip velocity -> joint rates -> cylinder rates -> valve
  commands; :mod:`hydrohaptic.teleop.flow`: the inverse flow model.
"""

from hydrohaptic.teleop.axes import AxisMap
from hydrohaptic.teleop.commands import PositionCommand, RateCommand, deadband
from hydrohaptic.teleop.coordinated import CoordinatedController, CoordinatedOutput, tip_servo
from hydrohaptic.teleop.feedback import (
    DirectForce,
    EnvironmentImpedance,
    FeedbackLaw,
    ForceDerivative,
    ImpedanceMatching,
    NoFeedback,
    StiffnessFeedback,
    impedance_match,
)
from hydrohaptic.teleop.flow import ValveParams, default_valves, orifice_flow, valve_command
from hydrohaptic.teleop.passivity import PassivityController
from hydrohaptic.teleop.registry import (
    SCHEME_NAMES,
    SchemeLoadError,
    available_schemes,
    make_scheme,
    register_scheme,
    scheme_spec,
    schemes,
    unregister_scheme,
)
from hydrohaptic.teleop.scheme import Scheme, SchemeOutput
from hydrohaptic.teleop.spec import Cue, Gain, LinearModel, OneDimLaw, SchemeSpec

__all__ = [
    "SCHEME_NAMES",
    "AxisMap",
    "CoordinatedController",
    "CoordinatedOutput",
    "Cue",
    "DirectForce",
    "EnvironmentImpedance",
    "FeedbackLaw",
    "ForceDerivative",
    "Gain",
    "ImpedanceMatching",
    "LinearModel",
    "NoFeedback",
    "OneDimLaw",
    "PassivityController",
    "PositionCommand",
    "RateCommand",
    "Scheme",
    "SchemeLoadError",
    "SchemeOutput",
    "SchemeSpec",
    "StiffnessFeedback",
    "ValveParams",
    "available_schemes",
    "default_valves",
    "deadband",
    "impedance_match",
    "make_scheme",
    "orifice_flow",
    "register_scheme",
    "scheme_spec",
    "schemes",
    "tip_servo",
    "unregister_scheme",
    "valve_command",
]
