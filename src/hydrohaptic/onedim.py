"""The 1-D master/slave system of seed 000 section 3, as parameters and a time-domain simulation.

The model (design.md section 4)::

    master   (m_m + m_h) x_m'' + B_c x_m' + K_c x_m = f_hand - f_fb
    hand     f_hand = B_h (x_des' - x_m') + K_h (x_des - x_m)
    slave    x_e  = H K_pos x_m       (position)
             x_e' = H K_vel x_m       (rate; with a deadband x_db for stiffness feedback)
    env.     f_e  = m_l x_e'' + B_e x_e' + K_e x_e
             (with a compliant machine, C_s > 0: f_e = (x_e - x_l) / C_s and
              m_l x_l'' + B_e x_l' + K_e x_l = f_e, x_l the load's position)
    feedback f_fb = K_for f_e                         (direct force)
             f_fb = K_for s/(tau_f s + 1) f_e         (filtered force derivative)
             K_c  -> clip(K_c + K_r |f_e|, K_c, K_max) (stiffness feedback, f_fb = 0)

Each scheme's command and feedback here are its 1-D law,
:attr:`hydrohaptic.teleop.SchemeSpec.oned` (:class:`~hydrohaptic.teleop.OneDimLaw`): a
scheme registered with :func:`hydrohaptic.teleop.register_scheme` with a 1-D law runs
here by name, and :func:`oned_schemes` lists them.

with the machine ``H = exp(-delay s) H_0(s)``, ``H_0`` ideal (1), first order
``1/(tau s + 1)`` or second order ``omega_n^2/(s^2 + 2 zeta omega_n s + omega_n^2)``.
The delay is exact here (a ring buffer of past master states), never a Pade approximant;
the linear analysis in :mod:`hydrohaptic.analysis` uses Pade and is checked against this.

Every parameter may be swept: :func:`simulate` takes arrays for any field and integrates
all grid points at once (numpy, vectorised over the grid, one loop over time).

Default numbers (all SI; assumptions unless cited):

- master: seed 000's maglev wrist — a light handle: ``m_m = 0.5 kg``, ``B_c = 5 N s/m``,
  ``K_c = 200 N/m`` (assumption, order of magnitude of desktop haptic handles);
- hand: passive compliance (seed 000, its ref. [10]): ``K_h = 300 N/m``, ``B_h = 10 N s/m``
  (assumption, within the range of relaxed-grasp hand models), ``m_h = 0``;
- load: the endpoint of a 20 t class machine, ``m_l = 2000 kg`` (effective arm mass
  reflected at the tip, tonnes), ``B_e = 1e5 N s/m`` (a heavily damped contact: soil or a
  log dragged on ground), ``K_e = 1e5 N/m`` (compliant contact) — assumptions;
- machine: first order with ``tau = 0.4 s`` (seed 000: "typical joint response delay for
  hydraulic machines is on the order of 0.4 s"), ``delay = 0`` unless set.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hydrohaptic.teleop.registry import SchemeLoadError, scheme_spec, schemes
from hydrohaptic.teleop.spec import OneDimLaw

Scheme = Literal["position-force", "rate-force", "rate-derivative", "rate-stiffness"]
MachineOrder = Literal["ideal", "first", "second"]
Hand = Literal["compliant", "force-source"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class OneDimParams:
    """Parameters of the 1-D master/slave loop, SI units.

    Attributes
    ----------
    m_m, B_c, K_c : float
        Master mass [kg], damping [N s/m], stiffness [N/m] (``K_c`` is ``K_nom`` for
        stiffness feedback).
    B_h, K_h, m_h : float
        Hand damping [N s/m], stiffness [N/m], mass [kg] (added to the master mass).
    m_l, B_e, K_e : float
        Environment (load) mass [kg], damping [N s/m], stiffness [N/m].
    C_s : float
        The machine's own compliance at the endpoint [m/N], in series between its
        position source ``x_e`` and the load (a hydraulic arm's oil columns). 0 (the
        default): a rigid machine, seed 000's model, ``f_e = E(s) x_e``; otherwise
        ``f_e = E(s) / (1 + C_s E(s)) x_e`` with ``E = m_l s^2 + B_e s + K_e``.
    machine : {"ideal", "first", "second"}
        Order of the machine response ``H_0``.
    tau : float
        First-order machine time constant [s].
    omega_n, zeta : float
        Second-order machine natural frequency [rad/s] and damping ratio [-].
    delay : float
        Pure transport delay of the machine [s].
    pade_order : int
        Pade order used for the delay in linear analysis.
    K_pos : float
        Position scaling slave/master [-].
    K_vel : float
        Rate gain, endpoint velocity per master displacement [1/s].
    K_for : float
        Force scaling master/slave [-].
    tau_f : float
        Time constant of the force-derivative filter [s].
    K_r : float
        Stiffness feedback gain [N/m per N].
    K_max : float
        Saturation of the master stiffness under stiffness feedback [N/m].
    x_db : float
        Deadband of the rate command (stiffness feedback) [m].
    hand : {"compliant", "force-source"}
        Hand model: passive compliance, or an operator who sets ``f_hand`` directly
        (``K_h = B_h = 0`` in the loop).
    """

    m_m: float = 0.5
    B_c: float = 5.0
    K_c: float = 200.0
    B_h: float = 10.0
    K_h: float = 300.0
    m_h: float = 0.0
    m_l: float = 2000.0
    B_e: float = 1.0e5
    K_e: float = 1.0e5
    C_s: float = 0.0
    machine: MachineOrder = "first"
    tau: float = 0.4
    omega_n: float = 5.0
    zeta: float = 0.7
    delay: float = 0.0
    pade_order: int = 6
    K_pos: float = 100.0
    K_vel: float = 100.0
    K_for: float = 5.0e-4
    tau_f: float = 0.05
    K_r: float = 0.05
    K_max: float = 5000.0
    x_db: float = 0.002
    hand: Hand = "compliant"

    def __post_init__(self) -> None:
        if self.machine not in ("ideal", "first", "second"):
            raise ValueError(f"machine must be ideal, first or second, not {self.machine!r}")
        if self.hand not in ("compliant", "force-source"):
            raise ValueError(f"hand must be compliant or force-source, not {self.hand!r}")
        for name in ("m_m", "m_l", "tau", "omega_n", "tau_f"):
            if not float(getattr(self, name)) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        # the gains too: a negative one turns the feedback into positive feedback (or the
        # command around), which no bound or deadband study of the schemes describes
        for name in ("B_c", "K_c", "B_h", "K_h", "m_h", "B_e", "K_e", "C_s", "zeta",
                     "delay", "K_pos", "K_vel", "K_for", "K_r", "K_max", "x_db"):
            v = float(getattr(self, name))
            if not (v >= 0.0 and np.isfinite(v)):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
        if int(self.pade_order) != self.pade_order or not 1 <= self.pade_order <= 12:
            raise ValueError(f"pade_order must be an integer in 1..12, got {self.pade_order!r}")

    # -- convenience -------------------------------------------------------------------
    @property
    def hand_stiffness(self) -> float:
        """Hand stiffness in the loop [N/m] (0 for a force-source hand)."""
        return 0.0 if self.hand == "force-source" else self.K_h

    @property
    def hand_damping(self) -> float:
        """Hand damping in the loop [N s/m] (0 for a force-source hand)."""
        return 0.0 if self.hand == "force-source" else self.B_h

    def with_(self, **changes: Any) -> OneDimParams:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """All parameters, JSON-ready."""
        return asdict(self)


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(OneDimParams))
_TEXT_FIELDS = {"machine", "hand"}


def parse_assignment(text: str, params: OneDimParams) -> OneDimParams:
    """Apply one ``NAME=VALUE`` assignment to ``params``.

    Raises
    ------
    ValueError
        Naming the parameter (or the bad text) when the name is unknown or the value invalid.

    Examples
    --------
    >>> parse_assignment("m_l=5000", OneDimParams()).m_l
    5000.0
    """
    if "=" not in text:
        raise ValueError(f"--set expects NAME=VALUE, got {text!r}")
    name, _, raw = text.partition("=")
    name = name.strip()
    raw = raw.strip()
    if name not in PARAM_NAMES:
        raise ValueError(f"unknown parameter {name!r} in --set {text!r}; "
                         f"known: {', '.join(PARAM_NAMES)}")
    value: Any
    if name in _TEXT_FIELDS:
        value = raw
    elif name == "pade_order":
        try:
            value = int(raw)
        except ValueError:
            raise ValueError(f"parameter {name!r}: {raw!r} is not an integer") from None
    else:
        try:
            value = float(raw)
        except ValueError:
            raise ValueError(f"parameter {name!r}: {raw!r} is not a number") from None
        if not np.isfinite(value):
            raise ValueError(f"parameter {name!r}: {raw!r} is not finite")
    try:
        return replace(params, **{name: value})
    except ValueError as exc:
        raise ValueError(f"parameter {name!r}: {exc}") from None


# ---------------------------------------------------------------------------------------
# time-domain simulation
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SimResult:
    """Trajectories of a (possibly vectorised) 1-D simulation.

    Arrays have shape ``(n_steps + 1, *grid_shape)``; ``t`` has shape ``(n_steps + 1,)``.
    Units: ``t`` [s], ``x_m``, ``x_e`` [m], ``v_m``, ``v_e`` [m/s], ``f_e``, ``f_fb``,
    ``f_hand`` [N], ``K_c`` [N/m], ``energy`` [J] (passivity observer, zeros without it).
    """

    t: FloatArray
    x_m: FloatArray
    v_m: FloatArray
    x_e: FloatArray
    v_e: FloatArray
    f_e: FloatArray
    f_fb: FloatArray
    f_hand: FloatArray
    K_c: FloatArray
    energy: FloatArray


def oned_schemes() -> tuple[str, ...]:
    """Names of the registered schemes that have a 1-D law (entry points included)."""
    return tuple(s.name for s in schemes() if s.oned is not None)


#: The built-in schemes with a 1-D law (every registered one: :func:`oned_schemes`).
SCHEMES: tuple[str, ...] = tuple(s.name for s in schemes(load=False) if s.oned is not None)


def oned_law(scheme: str) -> OneDimLaw:
    """The 1-D law of a registered scheme.

    Raises
    ------
    ValueError
        Unknown scheme, or one without a 1-D law (the message says which and lists the
        schemes that have one).
    """
    try:
        law = scheme_spec(scheme).oned
    except SchemeLoadError:
        raise
    except ValueError:
        raise ValueError(f"unknown scheme {scheme!r}; expected one of "
                         f"{', '.join(oned_schemes())}") from None
    if law is None:
        raise ValueError(f"scheme {scheme!r} has no 1-D law (SchemeSpec.oned is None); "
                         f"schemes with one: {', '.join(oned_schemes())}")
    return law


def deadband(x: ArrayLike, x_db: ArrayLike) -> FloatArray:
    """Rate command with a deadband (seed 000 eq. 3.17): ``sign(x) max(|x| - x_db, 0)`` [m]."""
    x = np.asarray(x, dtype=float)
    return np.sign(x) * np.maximum(np.abs(x) - np.asarray(x_db, dtype=float), 0.0)


def simulate(
    params: OneDimParams,
    scheme: str,
    *,
    duration: float,
    dt: float = 1e-3,
    x_des: float | ArrayLike = 0.0,
    x_m0: float | ArrayLike = 0.0,
    sweep: Mapping[str, ArrayLike] | None = None,
    passivity: bool = False,
    alpha_max: float = np.inf,
    decimate: int = 1,
) -> SimResult:
    """Integrate the 1-D loop of seed 000 section 3 with an exact transport delay.

    Semi-implicit Euler for the master, exact discretisation of the first-order machine
    lag (zero-order hold over ``dt``), semi-implicit Euler for the second order. The delay
    is a ring buffer of ``round(delay/dt)`` past master states (history = initial state).

    Parameters
    ----------
    params : OneDimParams
        Nominal parameters.
    scheme : str
        A registered scheme with a 1-D law (:func:`oned_schemes`).
    duration : float
        Simulated time [s].
    dt : float
        Step [s].
    x_des : float or array
        Constant hand target position (a step at t = 0) [m].
    x_m0 : float or array
        Initial master position [m] (the rest starts at zero).
    sweep : mapping, optional
        Numeric parameter name -> array; all arrays and ``x_des``/``x_m0`` broadcast to one
        grid, simulated at once.
    passivity : bool
        Wrap the force fed back to the master in a time-domain passivity
        observer/controller at the master port
        (:class:`hydrohaptic.teleop.passivity.PassivityController`).
    alpha_max : float
        Cap on the controller's damping [N s/m].
    decimate : int
        Keep every ``decimate``-th sample.

    Returns
    -------
    SimResult

    Examples
    --------
    >>> r = simulate(OneDimParams(), "rate-force", duration=1.0, x_des=0.005)
    >>> r.x_m.shape
    (1001,)
    """
    from hydrohaptic.teleop.passivity import PassivityController

    law = oned_law(scheme)
    if dt <= 0 or duration <= 0:
        raise ValueError("dt and duration must be > 0")
    sweep = dict(sweep or {})
    for name in sweep:
        if name not in PARAM_NAMES or name in _TEXT_FIELDS or name == "pade_order":
            raise ValueError(f"cannot sweep parameter {name!r}")
    arrays = {n: np.asarray(sweep.get(n, getattr(params, n)), dtype=float)
              for n in PARAM_NAMES if n not in _TEXT_FIELDS and n != "pade_order"}
    xd_in = np.asarray(x_des, dtype=float)
    xm0_in = np.asarray(x_m0, dtype=float)
    shape = np.broadcast_shapes(xd_in.shape, xm0_in.shape, *(a.shape for a in arrays.values()))
    P = {n: np.broadcast_to(a, shape) for n, a in arrays.items()}
    if params.hand == "force-source":
        P["K_h"] = np.zeros(shape)
        P["B_h"] = np.zeros(shape)
    mass = P["m_m"] + P["m_h"]
    delay = float(np.max(P["delay"]))
    if np.ptp(P["delay"]) > 0:
        raise ValueError("delay cannot be swept within one simulate call")
    n_d = int(round(delay / dt))

    rate = law.command == "rate"
    order = params.machine
    gain = P["K_vel"] if rate else P["K_pos"]
    x_des_v = np.broadcast_to(xd_in, shape)

    x_m = np.broadcast_to(xm0_in, shape).astype(float)
    v_m = np.zeros(shape)
    a_m = np.zeros(shape)
    # machine output y (velocity for rate, position for position) and its derivative
    y = np.zeros(shape)
    yd = np.zeros(shape)
    x_e = np.zeros(shape)
    fb = law.feedback(P)
    K_c = P["K_c"].copy()
    # ring buffer of (x_m, v_m, a_m) history; slot k holds the state of step n - n_d
    buf = np.zeros((max(n_d, 1), 3, *shape))
    buf[:, 0] = x_m
    pc = PassivityController(alpha_max=alpha_max) if passivity else None
    if pc is not None:
        pc.reset(shape)

    n_steps = int(round(duration / dt))
    n_keep = n_steps // decimate + 1
    out = {k: np.zeros((n_keep, *shape)) for k in
           ("x_m", "v_m", "x_e", "v_e", "f_e", "f_fb", "f_hand", "K_c", "energy")}
    decay = np.exp(-dt / P["tau"])
    w2 = P["omega_n"] ** 2
    two_zw = 2.0 * P["zeta"] * P["omega_n"]
    compliant = bool(np.any(P["C_s"] > 0.0))
    if compliant and np.any(P["C_s"] == 0.0):
        raise ValueError("C_s must be all zero or all positive within one simulate call")
    if compliant:
        # the load behind the machine's spring: semi-implicit Euler, stable and accurate
        # only well below its natural frequency
        w_load = np.sqrt((1.0 / P["C_s"] + P["K_e"]) / P["m_l"])
        k = int(np.argmax(w_load))
        if float(w_load.flat[k]) * dt > 0.2:
            raise ValueError(f"C_s: {float(P['C_s'].flat[k]):g} m/N with m_l "
                             f"{float(P['m_l'].flat[k]):g} kg rings at "
                             f"{float(w_load.flat[k]):.3g} rad/s, too fast for the 1-D "
                             f"simulation's dt {dt:g} s (needs omega dt <= 0.2)")
    x_l = np.zeros(shape)
    v_l = np.zeros(shape)
    ideal_implicit = ((order == "ideal") and (not rate) and n_d == 0 and law.direct_force
                      and not compliant)

    for n in range(n_steps + 1):
        # delayed master state seen by the machine
        if n_d > 0:
            slot = n % n_d
            xd, vd, ad = buf[slot, 0].copy(), buf[slot, 1].copy(), buf[slot, 2].copy()
        else:
            xd, vd, ad = x_m, v_m, a_m
        if law.deadband:
            u = gain * deadband(xd, P["x_db"])
            ud = gain * np.where(np.abs(xd) > P["x_db"], vd, 0.0)
        else:
            u = gain * xd
            ud = gain * vd
        # machine output and endpoint kinematics
        if order == "ideal":
            y_now, yd_now, ydd_now = u, ud, gain * ad
        elif order == "first":
            y_now, yd_now = y, (u - y) / P["tau"]
            ydd_now = (ud - yd_now) / P["tau"]
        else:
            y_now, yd_now = y, yd
            ydd_now = w2 * (u - y) - two_zw * yd
        if rate:
            v_e, a_e = y_now, yd_now
        else:
            x_e, v_e, a_e = y_now, yd_now, ydd_now
        if compliant:
            f_e = (x_e - x_l) / P["C_s"]
        else:
            f_e = P["m_l"] * a_e + P["B_e"] * v_e + P["K_e"] * x_e
        # feedback to the master: the scheme's 1-D law
        f_fb, K_c = fb.force(f_e, K_c)
        if pc is not None:
            f_fb = pc.step(f_fb, v_m, dt)
        f_hand = P["B_h"] * (0.0 - v_m) + P["K_h"] * (x_des_v - x_m)
        if ideal_implicit:
            # x_e'' = K_pos x_m'': the load mass adds to the master's (no delay, H = 1)
            f_fb_rest = P["K_for"] * (P["B_e"] * v_e + P["K_e"] * x_e)
            a_new = (f_hand - f_fb_rest - P["B_c"] * v_m - K_c * x_m) / (
                mass + P["K_for"] * gain * P["m_l"])
            f_fb = f_fb_rest + P["K_for"] * gain * P["m_l"] * a_new
            f_e = f_fb / np.where(P["K_for"] > 0, P["K_for"], 1.0)
        else:
            a_new = (f_hand - f_fb - P["B_c"] * v_m - K_c * x_m) / mass
        if n % decimate == 0:
            k = n // decimate
            out["x_m"][k], out["v_m"][k], out["x_e"][k] = x_m, v_m, x_e
            out["v_e"][k], out["f_e"][k], out["f_fb"][k] = v_e, f_e, f_fb
            out["f_hand"][k], out["K_c"][k] = f_hand, K_c
            if pc is not None:
                out["energy"][k] = pc.energy
        if n == n_steps:
            break
        # store the current state for the delay line (read back n_d steps later)
        if n_d > 0:
            buf[n % n_d, 0], buf[n % n_d, 1], buf[n % n_d, 2] = x_m, v_m, a_new
        # advance: master (semi-implicit Euler)
        a_m = a_new
        v_m = v_m + dt * a_new
        x_m = x_m + dt * v_m
        # machine
        if order == "first":
            y = u + (y - u) * decay
        elif order == "second":
            yd = yd + dt * ydd_now
            y = y + dt * yd
        if rate:
            x_e = x_e + dt * (v_e if order == "ideal" else 0.5 * (y_now + y))
        if compliant:
            v_l = v_l + dt * (f_e - P["B_e"] * v_l - P["K_e"] * x_l) / P["m_l"]
            x_l = x_l + dt * v_l
        fb.advance(f_e, dt)
    t = np.arange(n_keep, dtype=float) * (dt * decimate)
    return SimResult(t=t, **out)


def growth_ratio(signal: ArrayLike, t: ArrayLike, window: float) -> FloatArray:
    """Peak of ``|signal|`` over the last ``window`` seconds divided by the peak over the
    ``window`` before it; > 1 means growing (unstable), < 1 decaying. Shape: the grid.
    """
    s = np.abs(np.asarray(signal, dtype=float))
    t = np.asarray(t, dtype=float)
    last = t > t[-1] - window
    prev = (t > t[-1] - 2 * window) & ~last
    num = s[last].max(axis=0)
    den = s[prev].max(axis=0)
    return np.asarray(num / np.maximum(den, 1e-300))
