"""Named schemes, as used on the command line (``hydrohaptic simulate --scheme NAME``).

A name is ``COMMAND-FEEDBACK``: command ``position`` or ``rate``; feedback ``none``,
``force``, ``derivative``, ``stiffness`` or ``impedance`` (position only). The named
schemes of issue 4 are :data:`SCHEME_NAMES`; :func:`make_scheme` builds any valid pair.

Default gains suit the :class:`~hydrohaptic.master.MaglevMaster` (±5 mm handle, 20 N)
on a 20 t excavator (endpoint forces up to about 1e5 N); all are assumptions chosen for
that pairing and can be overridden by keyword:

=============  ============  ==================================================
parameter      default       meaning
=============  ============  ==================================================
K_pos          200 m/m       position scale (5 mm handle -> 1 m tip, indexing)
K_vel          100 1/s       rate gain (5 mm -> 0.5 m/s before the deadband)
x_db           5e-4 m        deadband half-width (10 % of the handle range)
v_max          0.8 m/s       tip speed clip
K_for          1e-4 N/N      force scale (1e5 N -> 10 N at the hand)
K_for_d        2e-5 s        force-derivative gain (N per N/s)
tau_d          0.05 s        derivative filter time constant
f_max          20 N          feedback force clip (the maglev's force limit)
K_nom          300 N/m       nominal handle stiffness
K_r            0.02 N/m/N    stiffness per newton of endpoint force
K_min, K_max   100, 3000 N/m stiffness saturation
Kdot_max       2e4 N/m/s     stiffness rate limit
env            (2000 kg, 2e4 N s/m, 1e5 N/m)  environment for impedance matching
mass_min       0.6 kg        the device mass (the maglev flotor)
=============  ============  ==================================================
"""

from __future__ import annotations

from typing import Any

from hydrohaptic.teleop.axes import AxisMap
from hydrohaptic.teleop.commands import PositionCommand, RateCommand
from hydrohaptic.teleop.feedback import (
    DirectForce,
    EnvironmentImpedance,
    FeedbackLaw,
    ForceDerivative,
    ImpedanceMatching,
    NoFeedback,
    StiffnessFeedback,
)
from hydrohaptic.teleop.scheme import Scheme

#: The scheme names of issue 4, in the order the CLI lists them.
SCHEME_NAMES: tuple[str, ...] = (
    "position-force",
    "rate-none",
    "rate-force",
    "rate-derivative",
    "rate-stiffness",
    "position-impedance",
)

COMMANDS = ("position", "rate")
FEEDBACKS = ("none", "force", "derivative", "stiffness", "impedance")

DEFAULTS: dict[str, Any] = {
    "K_pos": 200.0,
    "K_vel": 100.0,
    "x_db": 5.0e-4,
    "v_max": 0.8,
    "K_for": 1.0e-4,
    "K_for_d": 2.0e-5,
    "tau_d": 0.05,
    "f_max": 20.0,
    "K_nom": 300.0,
    "K_r": 0.02,
    "K_min": 100.0,
    "K_max": 3000.0,
    "Kdot_max": 2.0e4,
    "magnitude": True,
    "env": EnvironmentImpedance(m_l=2000.0, B_e=2.0e4, K_e=1.0e5),
    "mass_min": 0.6,
    "passivity": False,
    "alpha_max": float("inf"),
}


def available_schemes() -> tuple[str, ...]:
    """The named schemes of issue 4."""
    return SCHEME_NAMES


def make_scheme(
    name: str,
    *,
    axes: AxisMap | None = None,
    n: int | None = None,
    rate_hz: float = 1000.0,
    **params: Any,
) -> Scheme:
    """Build a scheme by name, e.g. ``make_scheme("rate-stiffness", K_r=0.05)``.

    Parameters
    ----------
    name : str
        ``COMMAND-FEEDBACK``, see the module docstring.
    axes : AxisMap, optional
        Master axes -> cabin frame; default identity on ``n`` (3) axes.
    n : int, optional
        Number of master axes when ``axes`` is not given.
    rate_hz : float
    **params
        Overrides of :data:`DEFAULTS`.

    Raises
    ------
    ValueError
        Unknown name or parameter, or an invalid combination.
    """
    try:
        cmd_name, fb_name = name.split("-", 1)
    except ValueError:
        raise ValueError(f"scheme name must be COMMAND-FEEDBACK, got {name!r}; "
                         f"named schemes: {', '.join(SCHEME_NAMES)}") from None
    if cmd_name not in COMMANDS or fb_name not in FEEDBACKS:
        raise ValueError(f"unknown scheme {name!r}; named schemes: {', '.join(SCHEME_NAMES)}")
    if fb_name == "impedance" and cmd_name != "position":
        raise ValueError("impedance matching (seed 000 eq. 3.6) needs position control")
    unknown = set(params) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown scheme parameter(s) {sorted(unknown)}; "
                         f"known: {sorted(DEFAULTS)}")
    p = {**DEFAULTS, **params}
    axis_map = axes if axes is not None else AxisMap.identity(3 if n is None else n)
    k = axis_map.n
    command: PositionCommand | RateCommand
    if cmd_name == "position":
        command = PositionCommand(p["K_pos"], n=k)
    else:
        command = RateCommand(p["K_vel"], p["x_db"], p["v_max"], n=k)
    feedback: FeedbackLaw
    if fb_name == "none":
        feedback = NoFeedback()
    elif fb_name == "force":
        feedback = DirectForce(p["K_for"], p["f_max"])
    elif fb_name == "derivative":
        feedback = ForceDerivative(p["K_for_d"], p["tau_d"], p["f_max"])
    elif fb_name == "stiffness":
        feedback = StiffnessFeedback(p["K_nom"], p["K_r"], p["K_min"], p["K_max"],
                                     p["Kdot_max"], p["magnitude"])
    else:
        feedback = ImpedanceMatching(p["K_pos"], p["K_for"], p["env"], p["mass_min"])
    if not isinstance(p["passivity"], bool):
        raise ValueError(f"passivity must be True or False, got {p['passivity']!r}")
    return Scheme(name, command, feedback, axis_map, rate_hz,
                  passivity=p["passivity"], alpha_max=float(p["alpha_max"]))
