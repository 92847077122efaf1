"""A teleoperation scheme as one object: :class:`SchemeSpec` and its parts.

A spec says everything the toolkit needs to know about a scheme, in every model it is
studied in:

- the full, per-axis scheme of the stations and the closed loop: which command and
  feedback laws :func:`~hydrohaptic.teleop.make_scheme` builds, from which gains
  (:class:`Gain`: name, default, unit);
- what a simulated force-target operator perceives (:class:`Cue`, computed from the gains);
- its law in seed 000's 1-D master/slave model (:class:`OneDimLaw`, run by
  :func:`hydrohaptic.onedim.simulate`), or None;
- its linear 1-D model (:class:`LinearModel`, used by :mod:`hydrohaptic.analysis`), or
  None where the scheme has none (stiffness feedback is nonlinear and studied by
  simulation).

The 1-D law and the linear model are plain callables and data on numpy arrays, so that
this package needs nothing of the layers that use them (onedim, analysis) and a user's
scheme is one file. The gain names of those two parts are the fields of
:class:`hydrohaptic.onedim.OneDimParams` (``K_pos``, ``K_vel``, ``K_for``, ``tau_f``,
``K_r``, ``K_c``, ``x_db``...), which differ from the full scheme's gains
(:data:`hydrohaptic.teleop.registry.DEFAULTS`).

Register a spec with :func:`hydrohaptic.teleop.register_scheme`; the built-in ones are in
:mod:`hydrohaptic.teleop.registry`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hydrohaptic.teleop.commands import PositionCommand, RateCommand
from hydrohaptic.teleop.feedback import FeedbackLaw

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
#: Gains of a full scheme by name (every known gain, defaults filled in).
Params = Mapping[str, Any]
#: 1-D parameters by name (fields of OneDimParams), as arrays of one grid's shape.
OneDimArrays = Mapping[str, FloatArray]
Mode = Literal["position", "rate"]
#: Channels a :class:`~hydrohaptic.operator.ForceTargetOperator` perceives.
CHANNELS: tuple[str, ...] = ("force", "stiffness", "display")


@dataclass(frozen=True)
class Gain:
    """One gain (or option) of a full scheme.

    Attributes
    ----------
    name : str
        Keyword of :func:`~hydrohaptic.teleop.make_scheme` (``"K_for"``).
    default : object
        Default value (a float for a gain; a bool or an object for an option).
    unit : str
        SI unit of the value (``"N/N"``, ``"1/s"``; ``"-"`` for a flag or an object).
    meaning : str
        One line: what the gain does.
    """

    name: str
    default: Any
    unit: str
    meaning: str


class Cue(NamedTuple):
    """What a simulated force-target operator perceives of a scheme.

    The operator believes the force is ``gain (cue - zero)``
    (:class:`~hydrohaptic.operator.ForceTargetOperator`).

    Attributes
    ----------
    channel : {"force", "stiffness", "display"}
        The channel felt or read.
    gain : float
        True cue-to-force gain: N per N of handle force, N per N/m of handle stiffness,
        1 for a display of the force in N.
    zero : float
        Cue at zero force, in the cue's unit (N, N/m, N).
    """

    channel: str
    gain: float
    zero: float


def display_cue(p: Params) -> Cue:
    """The cue of a scheme without force feedback: the force read on a display."""
    return Cue("display", 1.0, 0.0)


# -- the 1-D law ------------------------------------------------------------------------


class OneDimFeedback(Protocol):
    """One run's feedback law in the 1-D loop, vectorised over the run's grid.

    Made by :attr:`OneDimLaw.feedback` from the run's parameter arrays at the start of
    :func:`hydrohaptic.onedim.simulate`; holds its own state.
    """

    def force(self, f_e: FloatArray, K_c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """This step's feedback force f_fb [N] and master stiffness K_c [N/m].

        Parameters
        ----------
        f_e : array
            Endpoint force [N] this step.
        K_c : array
            The master stiffness so far [N/m] (return it unchanged if the law does not
            set it).
        """
        ...

    def advance(self, f_e: FloatArray, dt: float) -> None:
        """Advance the law's state over one step of ``dt`` [s] (``f_e`` [N])."""
        ...


@dataclass(frozen=True)
class OneDimLaw:
    """A scheme's law in seed 000's 1-D loop (what :func:`hydrohaptic.onedim.simulate` runs).

    Attributes
    ----------
    command : {"position", "rate"}
        ``x_e = H K_pos x_m`` or ``x_e' = H K_vel x_m``.
    feedback : callable
        ``feedback(P) -> OneDimFeedback``: the run's feedback law from the parameter
        arrays ``P`` (fields of :class:`~hydrohaptic.onedim.OneDimParams`, broadcast to the
        grid).
    gain : str
        The 1-D parameter that is the scheme's feedback gain: what a sweep scales
        (:mod:`hydrohaptic.experiments.sweep`) and, without a linear model, what the
        stability study bounds (``"K_for"``, ``"K_r"``).
    deadband : bool
        The command passes the deadband ``x_db`` (seed 000 eq. 3.17).
    direct_force : bool
        The feedback is ``f_fb = K_for f_e`` exactly, with no dynamics: with an ideal
        machine under position control and no delay the load mass then enters the
        master's equation and is solved implicitly.
    gain_grid : tuple of float
        Without a linear model: the values of ``gain`` on which the numerical stability
        study (convergence into the deadband, :mod:`hydrohaptic.analysis.stiffness`)
        searches the bound; empty where there is none.
    """

    command: Mode
    feedback: Callable[[OneDimArrays], OneDimFeedback]
    gain: str = "K_for"
    deadband: bool = False
    direct_force: bool = False
    gain_grid: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.command not in ("position", "rate"):
            raise ValueError(f"1-D command must be 'position' or 'rate', got {self.command!r}")


# -- the linear model -------------------------------------------------------------------


@dataclass(frozen=True)
class LinearModel:
    """A scheme's linear 1-D model, for :mod:`hydrohaptic.analysis`.

    With the command ``C(s)`` (``K_pos`` or ``K_vel / s``) and the feedback ``F(s)``
    (force per endpoint force), the loop ``F(s) C(s) = G L_num(s) / L_den(s)`` with the
    product gain ``G = K_pos K_for`` or ``K_vel K_for``; the closed-loop characteristic
    polynomial is ``M D_H L_den + G E N_H L_num`` (:func:`hydrohaptic.analysis.models.loop_polys`).

    Attributes
    ----------
    command : {"position", "rate"}
        ``C(s) = K_pos`` [-] or ``K_vel / s`` [1/s per s].
    loop : callable
        ``loop(P) -> (num, den)``: the coefficients (highest power first; scalars or
        arrays of the grid) of ``L_num`` and ``L_den``, the loop ``F C / G`` with common
        factors cancelled (rate + force derivative: ``(1,), (tau_f, 1)``).
    feedback : callable
        ``feedback(P, s) -> F(s)``: the feedback path at complex ``s`` [N/N], for the
        two-port and transparency analyses.
    gain_name : str
        How reports name ``G`` (``"K_vel*K_for"``).
    """

    command: Mode
    loop: Callable[[OneDimArrays], tuple[tuple[ArrayLike, ...], tuple[ArrayLike, ...]]]
    feedback: Callable[[OneDimArrays, ComplexArray], ComplexArray]
    gain_name: str = ""

    def __post_init__(self) -> None:
        if self.command not in ("position", "rate"):
            raise ValueError(f"linear command must be 'position' or 'rate', got "
                             f"{self.command!r}")
        if not self.gain_name:
            object.__setattr__(self, "gain_name",
                               "K_pos*K_for" if self.command == "position" else "K_vel*K_for")

    def command_gain(self, P: Mapping[str, Any]) -> Any:
        """``K_pos`` or ``K_vel`` from the parameters ``P``."""
        return P["K_pos"] if self.command == "position" else P["K_vel"]


# -- the spec ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SchemeSpec:
    """A teleoperation scheme, whole: register it with
    :func:`~hydrohaptic.teleop.register_scheme`.

    Attributes
    ----------
    name : str
        The scheme's name (``--scheme NAME``), conventionally ``COMMAND-FEEDBACK``.
    mode : {"position", "rate"}
        The full scheme's command: a tip displacement reference or a tip velocity.
    command : callable
        ``command(p, n) -> PositionCommand | RateCommand``: the command law for ``n``
        master axes from the gains ``p`` (every known gain, defaults filled in).
    feedback : callable
        ``feedback(p) -> FeedbackLaw``: the feedback law from the gains.
    cue : callable
        ``cue(p) -> Cue``: what a simulated force-target operator perceives.
    gains : tuple of Gain
        The gains this scheme reads, with defaults and units. A gain name another spec
        also declares must have the same default and unit (one meaning per name).
    oned : OneDimLaw or None
        Its law in the 1-D model; None if it has none.
    linear : LinearModel or None
        Its linear 1-D model; None if it has none (nonlinear laws studied numerically).
    summary : str
        One line for listings.
    comparison : tuple of (str, dict)
        Its entries in the force-target scheme comparison
        (:func:`hydrohaptic.experiments.trials.comparison_schemes`): a label and the gain
        overrides of each; empty: not compared.
    """

    name: str
    mode: Mode
    command: Callable[[Params, int], PositionCommand | RateCommand]
    feedback: Callable[[Params], FeedbackLaw]
    cue: Callable[[Params], Cue]
    gains: tuple[Gain, ...] = ()
    oned: OneDimLaw | None = None
    linear: LinearModel | None = None
    summary: str = ""
    comparison: tuple[tuple[str, dict[str, Any]], ...] = field(default=())

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or self.name != self.name.strip():
            raise ValueError(f"a scheme name must be a non-empty string without surrounding "
                             f"blanks, got {self.name!r}")
        if self.mode not in ("position", "rate"):
            raise ValueError(f"scheme {self.name!r}: mode must be 'position' or 'rate', got "
                             f"{self.mode!r}")
        for g in self.gains:
            if not isinstance(g, Gain):
                raise TypeError(f"scheme {self.name!r}: gains must be Gain objects, got "
                                f"{g!r}")
        names = [g.name for g in self.gains]
        if len(set(names)) != len(names):
            raise ValueError(f"scheme {self.name!r}: a gain is declared twice in {names}")
        for attr, kind in (("oned", OneDimLaw), ("linear", LinearModel)):
            v = getattr(self, attr)
            if v is not None and not isinstance(v, kind):
                raise TypeError(f"scheme {self.name!r}: {attr} must be a {kind.__name__} or "
                                f"None, got {type(v).__name__}")

    def perceived(self, p: Params) -> Cue:
        """The cue for the gains ``p``, checked: a known channel, finite numbers.

        Raises
        ------
        ValueError
            Naming the scheme, if its cue is not one a simulated operator can use.
        """
        c = Cue(*self.cue(p))
        if c.channel not in CHANNELS:
            raise ValueError(f"scheme {self.name!r}: cue channel must be one of "
                             f"{', '.join(CHANNELS)}, got {c.channel!r}")
        if not (math.isfinite(c.gain) and math.isfinite(c.zero)):
            raise ValueError(f"scheme {self.name!r}: cue gain and zero must be finite, got "
                             f"{c.gain!r}, {c.zero!r}")
        return Cue(c.channel, float(c.gain), float(c.zero))
