"""The identified model's endpoint-force estimator, a
:class:`~hydrohaptic.estimation.force.ForceEstimator`.

:class:`IdentifiedForce` is the chain of
:func:`hydrohaptic.estimation.pipeline.estimate_samples` made causal, one call per
feedback period: causal rates, model torque, tare, friction weights, point solve, zeros
at an end stop; flagged ``FORCE_ESTIMATOR``.
:func:`check_identification` checks that identified parameters fit a machine.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.estimation.force import FORCE_ESTIMATOR, cabin_force

if TYPE_CHECKING:
    from hydrohaptic.estimation.identification import Identification
    from hydrohaptic.machine import Machine


# --------------------------------------------------------------------------- identified model


def check_identification(machine: Machine, ident: Identification,
                         valve_names: Sequence[str] | None = None) -> None:
    """Check that identified parameters belong to ``machine`` (and its valves).

    Raises
    ------
    ValueError
        Naming the PARAMS.toml field and its value: ``model.model`` (unknown model, or
        ``seed000`` on a machine without exactly two planar joints), ``model.machine``
        (another machine), ``model.actuators`` (other actuators or order), ``params``
        (names not those of the model on this machine; a non-finite value) or
        ``valve_names`` (the device's valves are not the machine's actuators).

    Example
    -------
    >>> import hydrohaptic as hh
    >>> from hydrohaptic.estimation.identification import Identification
    >>> ident = Identification("log-loader-215", "seed000", ("a", "b", "c", "d"),
    ...                        np.ones(4), np.zeros(4), 1.0, {}, 10)
    >>> try:
    ...     check_identification(hh.load_machine("excavator-20t"), ident)
    ... except ValueError as exc:
    ...     print(str(exc).split(",")[0])
    model.machine: the parameters are for machine 'log-loader-215'
    """
    from hydrohaptic.estimation.endpoint import actuator_names
    from hydrohaptic.estimation.identification import MODELS, parameter_names

    if ident.model not in MODELS:
        raise ValueError(f"model.model: must be one of {', '.join(MODELS)}, got "
                         f"{ident.model!r}")
    if ident.machine != machine.name:
        raise ValueError(f"model.machine: the parameters are for machine {ident.machine!r}, "
                         f"this machine is {machine.name!r}")
    acts = actuator_names(machine)
    if ident.actuator_names and tuple(ident.actuator_names) != acts:
        raise ValueError(f"model.actuators: the parameters are for actuators "
                         f"{list(ident.actuator_names)}, machine {machine.name!r} has "
                         f"{list(acts)}")
    if valve_names is not None and sorted(valve_names) != sorted(acts):
        raise ValueError(f"valve_names: the device's valves {list(valve_names)} are not the "
                         f"actuators {list(acts)} of machine {machine.name!r}")
    k = len(machine.planar_index)
    if ident.model == "seed000" and k != 2:
        raise ValueError(f"model.model: 'seed000' needs exactly two planar joints; machine "
                         f"{machine.name!r} has {k}")
    if k == 0:
        raise ValueError(f"model.model: machine {machine.name!r} has no planar joints")
    expected = parameter_names(machine, ident.model, offsets=ident.offsets)
    names = tuple(ident.names)
    if names != expected:
        missing = [n for n in expected if n not in names]
        extra = [n for n in names if n not in expected]
        raise ValueError(f"params: the names are not those of model {ident.model!r} "
                         f"(offsets {ident.offsets}) on {machine.name!r}: missing {missing}, "
                         f"unexpected {extra}" + ("" if missing or extra else
                                                  f", order {list(names)}"))
    params = np.asarray(ident.params, dtype=float)
    if params.shape != (len(names),):
        raise ValueError(f"params: {params.size} values for {len(names)} names")
    for n, v in zip(names, params.tolist(), strict=True):
        if not math.isfinite(v):
            raise ValueError(f"params.{n}: must be finite, got {v!r}")


class IdentifiedForce:
    """Endpoint force from the pressures with an identified model, sample by sample.

    The chain of :func:`hydrohaptic.estimation.pipeline.estimate_samples` (``method="point"``,
    ``weights="friction"``), causal, one call per feedback period:

    1. ``qd``, ``qdd`` from the angles by
       :class:`~hydrohaptic.estimation.filters.CausalDifferentiator` (Butterworth order 2 at
       ``f_c``, backward differences): late by :attr:`lag_qd` / :attr:`lag_qdd`
       (49.6 / 54.6 ms at the default 5 Hz and 100 Hz calls);
    2. actuator forces ``p_head A_head - p_rod A_rod`` (valve order mapped to actuators),
       moment arms from the tables of :class:`~hydrohaptic.estimation.endpoint.Actuators`;
       with ``matched`` (default) the actuator forces go through the differentiator's
       low-pass (:class:`~hydrohaptic.estimation.filters.CausalLowpass`, fed on every
       call that feeds the angle filter, end stops included; restarted after non-finite
       pressures) and the model, arms and Jacobian use its low-passed angle, so the terms
       of the balance are late alike (:attr:`lag`, 44.6 ms at 5 Hz and 100 Hz calls;
       rates 49.6 ms, accelerations 54.6 ms). Unmatched, the pressures of
       now meet the rates of 50 ms ago: on a 20 s ``excite`` run in free motion the
       answer's RMS was 8.2-8.7 kN (dynamic, dynamic+friction) against 2.0-2.8 kN
       matched and 1.3-2.1 kN offline (docs/runtime.md);
    3. model torque ``Y(q, qd, qdd) theta`` with the identified parameters (what
       :meth:`Identification.torque` gives, ``with_offsets=False`` when taring; computed
       in Python floats with the parameters unpacked once — equal to it to 1e-9, tested);
    4. tare (``tare_s`` > 0): the calls of the first ``tare_s`` seconds (call count times
       ``dt``) are the tare window; each actuator's offset is the mean of
       ``F_act - tau_model_j / arm`` over its samples. Assumed: the tool touches nothing
       then, the arm is at rest or moving slowly enough for the model (the station starts
       with the valves neutral and the operator not yet armed), the residual left by the
       model at that pose is a constant per-actuator force for the rest of the session
       (the transducer offsets, but also whatever seal friction the cylinders hold at that
       moment, and the model's error at that pose), no drift afterwards. A sample whose
       ``reading.u`` is not all zero (valves not neutral) closes the window early; samples
       at an end stop or with non-finite data are left out. The window's calls answer
       zeros (``tare_calls``). A window with no usable sample keeps the identified
       ``F_0`` (or none) and logs ``tare_failed``. ``tare_s = 0``: no tare, the identified
       offsets are used;
    5. ``tau_ext = tau_model - tau_act``; the force at the tool point by weighted least
       squares of ``J^T F = tau_ext`` with the weights ``1 / (F_c dl/dq)^2``
       (:func:`~hydrohaptic.estimation.pipeline.friction_weights`, ``F_c`` identified or
       the description's);
    6. a cylinder within its cushion plus ``end_margin`` of an end (the geometry of
       :func:`~hydrohaptic.estimation.pipeline.end_stop_mask`): zeros instead, counted
       (``end_stop_calls``, ``end_stop_events``) with an ``end_stop`` /
       ``end_stop_cleared`` event pair through :attr:`on_event`.

    Non-finite angles (the filter is then not fed) or pressures give zeros
    (``invalid_calls``); the answer is never NaN. Returns the force of the machine on
    the environment, ``-F_end_B``.

    Parameters
    ----------
    machine : Machine
    valve_names : sequence of str
        The device's valve order (that of ``reading.p_head``).
    ident : Identification
        From :func:`hydrohaptic.estimation.cli.read_params` or ``identify_samples``.
    tare_s : float
        Tare window, s (0: no tare).
    dt : float
        Period of the calls, s (the station's feedback period).
    f_c : float
        Cutoff of the causal differentiator, Hz: 5 Hz, the offline filter's cutoff (on a
        5 s press run the inertia term's noise at 10 Hz doubled the steady-contact error,
        at 2 Hz the lag is 117 ms; docs/runtime.md).
    weights : {"friction", None}
        Weights of the joint equations of the point solve.
    end_margin : float
        Added to the cushion length for the end-stop test, m.
    on_event : callable(kind, detail), optional
        Event hook (the station sets it when left None).
    matched : bool
        Low-pass the actuator forces and the angle like the rates (step 2). Only when the
        source differentiates the angles itself; rates handed to :meth:`update` come with
        the signals as given.
    compiled : bool
        Model torque and weights in Python floats (default) or by
        :meth:`Identification.torque`, :func:`friction_weights`-style arrays and
        :func:`~hydrohaptic.estimation.endpoint.endpoint_force` (reference, ~0.4 ms).

    Raises
    ------
    ValueError
        Bad parameters (:func:`check_identification`), ``tare_s`` < 0, ``dt`` <= 0, a
        cutoff outside (0, 1 / (2 dt)), an unknown ``weights``.
    """

    code = FORCE_ESTIMATOR

    def __init__(self, machine: Machine, valve_names: Sequence[str], ident: Identification,
                 tare_s: float = 0.2, *, dt: float = 0.01, f_c: float = 5.0,
                 weights: str | None = "friction", end_margin: float = 0.005,
                 on_event: Callable[[str, str], None] | None = None,
                 compiled: bool = True, matched: bool = True) -> None:
        from hydrohaptic.estimation.endpoint import Actuators
        from hydrohaptic.estimation.filters import CausalDifferentiator, CausalLowpass, causal_lag
        from hydrohaptic.estimation.identification import V_EPS
        from hydrohaptic.estimation.pipeline import end_stop_tables, friction_band
        from hydrohaptic.estimation.regressors import sample_model_torque
        from hydrohaptic.kinematics_fast import FastPose

        names = tuple(valve_names)
        check_identification(machine, ident, names)
        if not (math.isfinite(tare_s) and tare_s >= 0.0):
            raise ValueError(f"tare_s: must be finite and >= 0 s, got {tare_s!r}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt: must be finite and > 0 s, got {dt!r}")
        if weights not in (None, "friction"):
            raise ValueError(f"weights: must be None or 'friction', got {weights!r}")
        if not (math.isfinite(end_margin) and end_margin >= 0.0):
            raise ValueError(f"end_margin: must be finite and >= 0 m, got {end_margin!r}")
        self.diff = CausalDifferentiator(machine.n, dt, f_c)  # ValueError for a bad f_c
        #: Delay of the rate / acceleration estimates for slow signals, s.
        self.lag_qd = float(self.diff.lag)
        self.lag_qdd = causal_lag(f_c, dt, derivative=2)
        self.matched = bool(matched)
        #: Delay of the answer for slow signals, s, when the source differentiates the
        #: angles itself: with ``matched`` the low-pass's (44.6 ms at 5 Hz and 100 Hz
        #: calls; the rates are 49.6 ms late, the accelerations 54.6 ms: the backward
        #: differences add half a sample each), else 0 (the pressures as they come).
        self.lag = causal_lag(f_c, dt, derivative=0) if self.matched else 0.0
        self.machine = machine
        self.ident = ident
        self.act = act = Actuators.from_machine(machine)
        self.tare_s = float(tare_s)
        self.dt = float(dt)
        self.weights = weights
        self.compiled = bool(compiled)
        self.on_event = on_event
        self._pose = FastPose(machine)
        n = machine.n
        self._n = n
        self._order = [names.index(a) for a in act.names]  # actuator i <- valve _order[i]
        self._force_filter = CausalLowpass(act.n, dt, f_c)
        # actuators: (joint, A_head, A_rod, q grid, arm grid, F_c, b, F_0)
        par = dict(zip(ident.names, np.asarray(ident.params, dtype=float).tolist(),
                       strict=True))
        self._acts: list[tuple[int, float, float, NDArray[np.float64],
                               NDArray[np.float64], float, float, float]] = []
        friction = ident.model == "dynamic+friction"
        for i, a in enumerate(act.names):
            self._acts.append((int(act.joint_index[i]), float(act.area_head[i]),
                               float(act.area_rod[i]), np.ascontiguousarray(act.q_grid[i]),
                               np.ascontiguousarray(act.arm_grid[i]),
                               par[f"{a}.F_c"] if friction else 0.0,
                               par[f"{a}.b"] if friction else 0.0,
                               par.get(f"{a}.F_0", 0.0) if ident.offsets else 0.0))
        self._band = friction_band(machine, act, ident).tolist()
        # the model torque: the per-sample evaluator generated from the regressor's one
        # definition, with the parameters as identified and with the offsets zeroed
        self._torque = sample_model_torque(machine, ident.model, act, ident.offsets, V_EPS)
        theta = np.asarray(ident.params, dtype=float)
        self._theta = theta.tolist()
        if ident.offsets:
            theta = theta.copy()
            theta[-act.n:] = 0.0
        self._theta_tare = theta.tolist()
        self._stops = end_stop_tables(machine)
        self._end_margin = float(end_margin)
        #: Per-actuator force removed (N, N m for a motor), actuator order: the tare once
        #: done, the identified ``F_0`` before (with ``tare_s`` = 0 the model adds ``F_0``
        #: and this is zero).
        self.force_offset = (np.array([r[7] for r in self._acts]) if tare_s > 0.0
                             else np.zeros(act.n))
        self._tare_sum = [0.0] * act.n
        self._n_tare = self._window_calls() if tare_s > 0 else 0
        self._tare_start = 0  # call count at which the tare window opened
        self.retares = 0
        #: Whether the tare is done (True from the start when ``tare_s`` is 0).
        self.tare_done = tare_s <= 0.0
        self.calls = 0
        self.estimates = 0
        self.tare_calls = 0
        self.tare_samples = 0
        self.end_stop_calls = 0
        self.end_stop_events = 0
        self.invalid_calls = 0
        self.at_end_stop = False
        #: What the last call answered: "estimate", "tare", "end_stop" or "invalid".
        self.status = "tare" if not self.tare_done else "estimate"
        self._zero = [0.0, 0.0, 0.0]
        self._f_C = [0.0, 0.0, 0.0]

    # ------------------------------------------------------------------ pieces

    def end_stop(self, q: Sequence[float]) -> list[str]:
        """Names of the cylinders within their cushion plus ``end_margin`` of an end at
        ``q`` (rad): the test of :func:`~hydrohaptic.estimation.pipeline.end_stop_mask`."""
        return [t.name for t in self._stops if t.near_end(q[t.joint], self._end_margin)]

    def model_torque(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float],
                     arms: Sequence[float], with_offsets: bool) -> list[float]:
        """Model joint torques (n,), N m, at one sample: ``Identification.torque``, by
        :func:`~hydrohaptic.estimation.regressors.sample_model_torque`.

        Parameters
        ----------
        q, qd, qdd : sequences of n floats
            rad, rad/s, rad/s^2.
        arms : sequence of n_a floats
            Moment arms of the actuators at ``q``, m/rad.
        with_offsets : bool
            Add the identified ``F_0``.
        """
        return self._torque(q, qd, qdd, arms, self._theta if with_offsets else self._theta_tare)

    # ------------------------------------------------------------------ the estimate

    def update(self, q: NDArray[np.float64], p_head: NDArray[np.float64],
               p_rod: NDArray[np.float64], neutral: bool = True,
               qd: NDArray[np.float64] | None = None,
               qdd: NDArray[np.float64] | None = None) -> list[float]:
        """One sample; the environment's force on the tool ``F_end_B`` (N, base frame) as
        :func:`~hydrohaptic.estimation.pipeline.estimate_samples` gives it, zeros during
        the tare, at an end stop or for non-finite input (:attr:`status` says which).

        Parameters
        ----------
        q : (n,) array
            Joint angles, rad.
        p_head, p_rod : (n_a,) arrays
            Chamber pressures in valve order, Pa.
        neutral : bool
            Whether the valves are neutral (a False closes the tare window).
        qd, qdd : (n,) arrays, optional
            Rates (rad/s) and accelerations (rad/s^2) to use instead of the causal
            differentiator's (which is then not fed): tests, replays.
        """
        k = self.calls - self._tare_start
        self.calls += 1
        in_window = not self.tare_done and neutral and k < self._n_tare
        if not self.tare_done and not in_window:
            self._finish_tare()
        ql = q.tolist() if isinstance(q, np.ndarray) else [float(x) for x in q]
        if not all(map(math.isfinite, ql)):
            return self._answer_invalid(in_window)
        if (qd is None) != (qdd is None):
            raise ValueError("qd and qdd: give both (rates of your own) or neither")
        own_rates = qd is None
        if own_rates:
            qd_a, qdd_a = self.diff.update(q)
            qdl, qddl = qd_a.tolist(), qdd_a.tolist()
        else:
            qdl, qddl = np.asarray(qd, dtype=float).tolist(), np.asarray(qdd, dtype=float).tolist()
        ph = p_head.tolist() if isinstance(p_head, np.ndarray) else list(p_head)
        pr = p_rod.tolist() if isinstance(p_rod, np.ndarray) else list(p_rod)
        matched = own_rates and self.matched
        if not (all(map(math.isfinite, ph)) and all(map(math.isfinite, pr))
                and all(map(math.isfinite, qdl)) and all(map(math.isfinite, qddl))):
            if matched:  # the force filter restarts at the next valid sample
                self._force_filter.reset()
            return self._answer_invalid(in_window)
        order = self._order
        F_act = [ph[order[i]] * Ah - pr[order[i]] * Ar
                 for i, (_, Ah, Ar, _, _, _, _, _) in enumerate(self._acts)]
        if matched:
            # every term of the balance as late as the rates: the low-passed angle and
            # actuator forces, fed whenever the angle filter is (an end stop included)
            F_act = self._force_filter.update(F_act)
        stops = self.end_stop(ql)  # on the raw angle
        self._end_stop_events(stops)
        if stops and not in_window:
            self.end_stop_calls += 1
            self.status = "end_stop"
            return self._zero
        if matched:
            ql = self.diff.q_f.tolist()
        arms = [float(np.interp(ql[j], qg, ag)) for j, _, _, qg, ag, _, _, _ in self._acts]
        with_off = self.tare_s <= 0.0
        if self.compiled:
            tau_model = self.model_torque(ql, qdl, qddl, arms, with_off)
        else:
            tau_model = self.ident.torque(self.machine, np.array([ql]), np.array([qdl]),
                                          np.array([qddl]), self.act,
                                          with_offsets=with_off)[0].tolist()
        if in_window:
            self.tare_calls += 1
            self.status = "tare"
            if not stops:
                for i, (j, *_rest) in enumerate(self._acts):
                    self._tare_sum[i] += F_act[i] - tau_model[j] / arms[i]
                self.tare_samples += 1
            return self._zero
        return self._solve(q, ql, arms, F_act, tau_model)

    def _solve(self, q: NDArray[np.float64], ql: list[float], arms: list[float],
               F_act: list[float], tau_model: list[float]) -> list[float]:
        n = self._n
        off = self.force_offset.tolist()
        tau_ext = list(tau_model)
        W = [1.0] * n
        sds = [abs(arms[i]) * self._band[i] for i in range(len(arms))]
        floor = 1e-9 * max(sds) + 1e-300
        for i, (j, *_rest) in enumerate(self._acts):
            tau_ext[j] -= (F_act[i] - off[i]) * arms[i]
            if self.weights == "friction":
                W[j] = 1.0 / max(sds[i], floor) ** 2
        if self.compiled:
            self._pose.update(np.asarray(ql, dtype=float))
            w = np.sqrt(np.array(W))
            A = self._pose.J.T * w[:, None]
            F = np.linalg.lstsq(A, np.array(tau_ext) * w, rcond=1e-10)[0]
        else:
            from hydrohaptic.estimation.endpoint import endpoint_force

            F = endpoint_force(self.machine, np.asarray(ql, dtype=float), np.array(tau_ext),
                               method="point",
                               weights=np.array(W) if self.weights == "friction" else None)
        out = F.tolist()
        if not all(map(math.isfinite, out)):
            self.invalid_calls += 1
            self.status = "invalid"
            return self._zero
        self.estimates += 1
        self.status = "estimate"
        return [float(out[0]), float(out[1]), float(out[2])]

    def _window_calls(self) -> int:
        """Calls in a tare window of ``tare_s``: every call at or before ``tare_s``."""
        return int(math.floor(self.tare_s / self.dt + 1e-9)) + 1

    def retare(self, tare_s: float | None = None) -> None:
        """Open a new tare window at the next call (``tare_s`` s, default the source's, or
        0.2 s when it was built without a tare), as at the start: the arm in free air, at
        rest, the valves neutral (a call with the valves moving closes it, a window with
        no usable sample keeps the present offsets and logs ``tare_failed``). The calls of
        the window answer zeros. Raises ValueError for a ``tare_s`` not finite and > 0."""
        s = self.tare_s if tare_s is None and self.tare_s > 0.0 else (
            0.2 if tare_s is None else tare_s)
        if not (math.isfinite(s) and s > 0.0):
            raise ValueError(f"tare_s: must be finite and > 0 s, got {tare_s!r}")
        if self.tare_s <= 0.0:
            # built without a tare: the model added the identified F_0; from now on the
            # offsets are removed as force_offset (the identified ones until the tare)
            self.force_offset = np.array([r[7] for r in self._acts])
        self.tare_s = float(s)
        self._n_tare = self._window_calls()
        self._tare_start = self.calls
        self._tare_sum = [0.0] * len(self._acts)
        self.tare_samples = 0
        self.tare_done = False
        self.retares += 1
        self._emit("force_retare", f"tare window of {self.tare_s:.2f} s opened")

    def _answer_invalid(self, in_window: bool) -> list[float]:
        self.invalid_calls += 1
        if in_window:
            self.tare_calls += 1
        self.status = "invalid"
        return self._zero

    def _finish_tare(self) -> None:
        self.tare_done = True
        if self.tare_samples > 0:
            self.force_offset = np.array([s / self.tare_samples for s in self._tare_sum])
            self._emit("force_tare", f"{self.tare_samples} samples; offsets "
                       f"{[round(float(x), 1) for x in self.force_offset]} N")
        else:
            self._emit("tare_failed", "no usable sample in the tare window (valves moved, "
                       "end stop or bad data): offsets kept")

    def _end_stop_events(self, stops: list[str]) -> None:
        now = bool(stops)
        if now == self.at_end_stop:
            return
        self.at_end_stop = now
        if now:
            self.end_stop_events += 1
            self._emit("end_stop", f"{', '.join(stops)} within cushion + "
                       f"{self._end_margin * 1e3:.0f} mm of an end: endpoint force zero")
        else:
            self._emit("end_stop_cleared", "cylinders clear of their ends")

    def _emit(self, kind: str, detail: str) -> None:
        if self.on_event is not None:
            self.on_event(kind, detail)

    def __call__(self, q: NDArray[np.float64], p_head: NDArray[np.float64],
                 p_rod: NDArray[np.float64], u: NDArray[np.float64] | None = None
                 ) -> list[float]:
        """The :class:`~hydrohaptic.estimation.force.ForceEstimator` call: f_e, the force
        of the machine on the environment, cabin frame, N (``-F_end_B`` turned by
        :func:`~hydrohaptic.estimation.force.cabin_force`); the valves count as neutral
        when ``u`` is None or all zero."""
        neutral = bool(np.all(u == 0.0)) if u is not None and len(u) else True
        F = self.update(q, p_head, p_rod, neutral=neutral)
        return cabin_force(self._pose, F, q, self._f_C)

    def warm_up(self, q: NDArray[np.float64], p_head: NDArray[np.float64],
                p_rod: NDArray[np.float64]) -> None:
        """Compile the kernels of :meth:`__call__` on a sample without changing any state
        (no tare-window sample, no filter step): the pose kernel."""
        self._pose.update(np.ascontiguousarray(q, dtype=float))

    def summary(self) -> dict[str, Any]:
        """Counts and the tare for the station's JSON summary."""
        return {"model": self.ident.model, "calls": self.calls, "estimates": self.estimates,
                "tare_done": self.tare_done, "tare_calls": self.tare_calls,
                "retares": self.retares,
                "tare_samples": self.tare_samples,
                "force_offset_N": [float(x) for x in self.force_offset],
                "end_stop_calls": self.end_stop_calls,
                "end_stop_events": self.end_stop_events,
                "invalid_calls": self.invalid_calls, "lag_qd_s": self.lag_qd,
                "lag_qdd_s": self.lag_qdd, "matched": self.matched, "lag_s": self.lag}
