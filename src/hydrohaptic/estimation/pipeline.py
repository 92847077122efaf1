"""From logs to identified models and endpoint-force estimates (the CLI's work).

:func:`load_samples` reads what a real machine records (encoder angles, chamber pressures)
and, where present, the simulation's truth; :func:`identify_samples` fits a model;
:func:`estimate_samples` turns pressures into ``F_end_B`` with a model. Velocities and
accelerations come from the zero-phase filter (:mod:`.filters`): logs are processed
offline.

Estimation steps, per sample: ``tau_act`` from the pressures (:mod:`.endpoint`), the model
torque ``Y(q, qd, qdd) theta`` (friction at the filtered cylinder velocity), optionally a
**tare**: over the first ``tare_s`` seconds of the run the machine is taken to be free of
contact, and the mean force offset of each actuator there (which holds the transducers'
calibration offsets of this run) is removed for the rest of it; then
``F_end_B = J^-T tau_ext``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from hydrohaptic.chain import FloatArray
from hydrohaptic.datalog import read_log
from hydrohaptic.datalog.mcap_log import LogError
from hydrohaptic.estimation.endpoint import (
    Actuators,
    actuator_force,
    endpoint_force,
    external_torque,
)
from hydrohaptic.estimation.filters import zero_phase_derivatives, zero_phase_lowpass
from hydrohaptic.estimation.identification import (
    MODELS,
    STATIC_MODELS,
    Identification,
    cycle_clusters,
    hold_clusters,
    identify_torques,
    static_mask,
)
from hydrohaptic.machine import Machine

REQUIRED_TOPICS = ("/machine/joint_state", "/machine/pressures")
#: Fewest samples of a run, and the least fraction of them that must be physical
#: (:func:`physical_samples`), for :func:`load_samples` to go on.
MIN_SAMPLES = 20
MIN_VALID_FRACTION = 0.5
#: How far past its limits a logged joint angle may be, rad (soft limits, encoder noise).
JOINT_LIMIT_MARGIN = 0.2
#: Fewest holds for the dynamic fits to cluster their robust covariance by move-hold cycle
#: (:func:`~hydrohaptic.estimation.identification.cycle_clusters`); fewer: time blocks.
MIN_CYCLES = 4


@dataclass
class Samples:
    """Measured (and, from simulation, true) signals of one run, on common sample times.

    Attributes
    ----------
    machine : Machine
    actuators : Actuators
    t : (N,) array, s
    q : (N, n) array
        Encoder angles, rad.
    p_head, p_rod : (N, n_a) arrays
        Transducer pressures, Pa.
    qd, qdd : (N, n) arrays
        Zero-phase filtered rate (rad/s) and acceleration (rad/s^2).
    F_true_B : (N, 3) array or None
        ``/truth/endpoint_force`` (N), simulated runs only.
    metadata : dict
    truncated : bool
        The log had no MCAP footer (its writer was killed or the file was cut): these are
        the samples of its complete chunks (``recovered`` says what was read).
    recovered : dict or None
        :meth:`~hydrohaptic.datalog.LogData.recovered` of a truncated log.
    rejected : dict
        Samples left out as non-physical (:func:`physical_samples`), by reason (``total``,
        ``pressure``, ``joint_angle``, ``truth``) and the first one (``first``).
    """

    machine: Machine
    actuators: Actuators
    t: FloatArray
    q: FloatArray
    p_head: FloatArray
    p_rod: FloatArray
    qd: FloatArray
    qdd: FloatArray
    F_true_B: FloatArray | None
    metadata: dict[str, Any]
    truncated: bool = False
    recovered: dict[str, Any] | None = None
    rejected: dict[str, Any] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        """Median sample period, s."""
        return float(np.median(np.diff(self.t)))

    def actuator_forces(self) -> FloatArray:
        """``p_head A_head - p_rod A_rod`` per actuator (N, n_a), N (motor: N m)."""
        return actuator_force(self.p_head, self.p_rod, self.actuators.area_head,
                              self.actuators.area_rod)

    def joint_torques(self, force_offset: FloatArray | None = None) -> FloatArray:
        """Actuator joint torques (N, n), N m, less ``force_offset`` (n_a,) N if given."""
        F = self.actuator_forces()
        if force_offset is not None:
            F = F - force_offset
        return self.actuators.torque_from_force(F, self.actuators.moment_arms(self.q),
                                                self.machine.n)


def machine_of_log(metadata: dict[str, Any], path: Path) -> Machine:
    """The machine a log was recorded with: its stored description, else its name."""
    from hydrohaptic.machine import load_machine, machine_from_spec
    from hydrohaptic.machines import MachineError

    spec = metadata.get("machine_spec")
    try:
        if isinstance(spec, dict):
            return machine_from_spec(spec)
        name = metadata.get("machine")
        if isinstance(name, str):
            return load_machine(name)
    except MachineError as exc:
        raise LogError(f"{path}: the machine recorded in the log is not valid: {exc}") from None
    raise LogError(f"{path}: metadata names no machine (keys 'machine' / 'machine_spec')")


def _align(t_ref: FloatArray, t: FloatArray, x: FloatArray) -> FloatArray:
    if len(t) == len(t_ref) and np.allclose(t, t_ref):
        return x
    return np.stack([np.interp(t_ref, t, x[:, k]) for k in range(x.shape[1])], axis=1)


def _times(p: Path, topic: str, t: FloatArray) -> None:
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0.0)):
        bad = np.flatnonzero(~np.isfinite(t))
        k = int(bad[0]) if bad.size else int(np.flatnonzero(np.diff(t) < 0.0)[0]) + 1
        raise LogError(f"{p}: {topic}: time stamps must be finite and not decrease; message "
                       f"{k} has t = {t[k]!r} s" + (f" after {t[k - 1]!r} s" if k else ""))


def physical_samples(machine: Machine, q: FloatArray, p_head: FloatArray, p_rod: FloatArray,
                     F_true: FloatArray | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Which samples are physical, and a count of the others by reason.

    A sample is left out when a pressure is not finite, below zero absolute or above the
    transducers' full scale (``sensors.pressure_range``) by more than their error budget
    (``pressure_accuracy`` plus four standard deviations of ``pressure_noise``, of full
    scale: 280 kPa on the bundled machines); when a joint angle is not finite or more than
    ``JOINT_LIMIT_MARGIN`` rad past its limits; or when the simulation's truth force is not
    finite. Transducers cannot read outside their range (the simulated ones clip to it), so
    such a value is a corrupt or forged log, not a measurement.

    Returns
    -------
    keep : (N,) bool array
    rejected : dict
        ``total``, ``pressure``, ``joint_angle``, ``truth`` (counts) and ``first``: the first
        left-out sample and why, in words (None when none is).
    """
    sens = machine.spec.sensors
    fs = float(sens.pressure_range)
    tol = (float(sens.pressure_accuracy) + 4.0 * float(sens.pressure_noise)) * fs
    with np.errstate(invalid="ignore"):
        p_all = np.concatenate([p_head, p_rod], axis=1)
        p_bad = ~np.all(np.isfinite(p_all) & (p_all >= -tol) & (p_all <= fs + tol), axis=1)
        lo = machine.lower - JOINT_LIMIT_MARGIN
        hi = machine.upper + JOINT_LIMIT_MARGIN
        q_bad = ~np.all(np.isfinite(q) & (q >= lo) & (q <= hi), axis=1)
        f_bad = (np.zeros(len(q), dtype=bool) if F_true is None
                 else ~np.all(np.isfinite(F_true), axis=1))
    keep = ~(p_bad | q_bad | f_bad)
    first = None
    if not keep.all():
        k = int(np.flatnonzero(~keep)[0])
        if p_bad[k]:
            n_a = p_head.shape[1]
            bad = ~(np.isfinite(p_all[k]) & (p_all[k] >= -tol) & (p_all[k] <= fs + tol))
            i = int(np.flatnonzero(bad)[0])
            side = "p_head" if i < n_a else "p_rod"
            first = (f"{side}[{i % n_a}] = {p_all[k, i]:.6g} Pa (transducers read 0..{fs:.4g} "
                     f"Pa absolute, +-{tol:.3g} Pa)")
        elif q_bad[k]:
            bad = ~(np.isfinite(q[k]) & (q[k] >= lo) & (q[k] <= hi))
            j = int(np.flatnonzero(bad)[0])
            first = (f"q[{j}] ({machine.joint_names[j]}) = {q[k, j]:.6g} rad (limits "
                     f"{machine.lower[j]:.4g}..{machine.upper[j]:.4g} rad)")
        else:
            first = "/truth/endpoint_force is not finite"
        first = f"sample {k}, {first}"
    return keep, {"total": int((~keep).sum()), "pressure": int(p_bad.sum()),
                  "joint_angle": int(q_bad.sum()), "truth": int(f_bad.sum()), "first": first}


def load_samples(path: str | Path, f_c: float = 5.0) -> Samples:
    """Read a run log (see :mod:`hydrohaptic.datalog`).

    A truncated log (no MCAP footer) gives the samples of its complete chunks, marked
    ``truncated`` (with ``recovered``: what was read); the caller says whether that will
    do (``hydrohaptic estimate`` refuses it without ``--allow-truncated``). Samples that are
    not physical (:func:`physical_samples`) are left out and counted in ``rejected``; the
    rates and accelerations are derived from the samples kept.

    Raises
    ------
    LogError
        If the file is missing or unreadable, lacks ``/machine/joint_state`` or
        ``/machine/pressures`` (a truncated log: nothing of them recovered), has fewer than
        ``MIN_SAMPLES`` samples, time stamps that are not finite or decrease, fewer than
        ``MIN_VALID_FRACTION`` of them physical, or names no valid machine.
    """
    p = Path(path)
    log = read_log(p)
    missing = [tp for tp in REQUIRED_TOPICS if tp not in log.messages]
    if missing:
        if log.truncated:
            raise LogError(f"{p}: truncated log (no MCAP footer: its writer was killed or "
                           f"the file was cut), nothing of {', '.join(missing)} in its "
                           f"complete chunks ({log.recovered_text()})")
        raise LogError(f"{p}: log lacks topic(s) {', '.join(missing)} "
                       f"(has: {', '.join(log.topics) or 'none'})")
    machine = machine_of_log(log.metadata, p)
    js = log.topic("/machine/joint_state")
    pr = log.topic("/machine/pressures")
    for topic, fields, arr in (("/machine/joint_state", ("t", "q"), js),
                               ("/machine/pressures", ("t", "p_head", "p_rod"), pr)):
        lacking = [f for f in fields if f not in arr]
        if lacking:
            raise LogError(f"{p}: {topic} lacks field(s) {', '.join(lacking)}")
    t = js["t"]
    if len(t) < MIN_SAMPLES:
        raise LogError(f"{p}: only {len(t)} samples on /machine/joint_state (need >= "
                       f"{MIN_SAMPLES})")
    q = js["q"]
    if q.ndim != 2 or q.shape[1] != machine.n or t.ndim != 1:
        raise LogError(f"{p}: /machine/joint_state q has shape {q.shape}, expected "
                       f"(N, {machine.n}) for {machine.name}")
    act = Actuators.from_machine(machine)
    names = log.metadata.get("valve_names")
    if names is not None and (not isinstance(names, list) or tuple(names) != act.names):
        raise LogError(f"{p}: valve order {names} differs from the machine's {list(act.names)}")
    for key in ("p_head", "p_rod"):
        if pr[key].ndim != 2 or pr[key].shape[1] != act.n or pr["t"].ndim != 1:
            raise LogError(f"{p}: /machine/pressures has {key} of shape {pr[key].shape}, "
                           f"expected (N, {act.n}) for the actuators {list(act.names)}")
    _times(p, "/machine/joint_state", t)
    _times(p, "/machine/pressures", pr["t"])
    p_head = _align(t, pr["t"], pr["p_head"])
    p_rod = _align(t, pr["t"], pr["p_rod"])
    F_true = None
    if "/truth/endpoint_force" in log.messages:
        tf = log.topic("/truth/endpoint_force")
        if "f" not in tf or tf["f"].ndim != 2 or tf["f"].shape[1] != 3:
            raise LogError(f"{p}: /truth/endpoint_force f must be (N, 3)")
        _times(p, "/truth/endpoint_force", tf["t"])
        F_true = _align(t, tf["t"], tf["f"])
    keep, rejected = physical_samples(machine, q, p_head, p_rod, F_true)
    need = max(MIN_SAMPLES, math.ceil(MIN_VALID_FRACTION * len(t)))
    if int(keep.sum()) < need:
        raise LogError(f"{p}: {rejected['total']} of {len(t)} samples are not physical "
                       f"({_reasons(rejected)}; the first: {rejected['first']}); too few "
                       f"remain ({int(keep.sum())}, need {need})")
    if not keep.all():
        t, q, p_head, p_rod = t[keep], q[keep], p_head[keep], p_rod[keep]
        F_true = None if F_true is None else F_true[keep]
    dt = float(np.median(np.diff(t)))
    if not dt > 0.0:
        raise LogError(f"{p}: /machine/joint_state: the median sample period is {dt!r} s")
    qd, qdd = zero_phase_derivatives(q, dt, f_c=min(f_c, 0.45 / dt))
    return Samples(machine, act, t, q, p_head, p_rod, qd, qdd, F_true, log.metadata,
                   truncated=log.truncated,
                   recovered=log.recovered() if log.truncated else None, rejected=rejected)


def _reasons(rejected: dict[str, Any]) -> str:
    """The counts of :func:`physical_samples` in words."""
    words = {"pressure": "pressure", "joint_angle": "joint angle", "truth": "truth force"}
    return ", ".join(f"{rejected[k]} {w}" for k, w in words.items() if rejected.get(k))


def rejected_text(s: Samples) -> str | None:
    """A warning for the samples :func:`load_samples` left out (None when none was)."""
    r = s.rejected
    if not r.get("total"):
        return None
    return (f"{r['total']} non-physical samples left out ({_reasons(r)}; the first: "
            f"{r['first']})")


# --------------------------------------------------------------------------- identification


def calibration_sensitivity(s: Samples) -> tuple[FloatArray, FloatArray]:
    """Sensitivity (N, n, 4 n_a) of the joint torques to each transducer's offset (Pa) and
    gain error (-), and their variances from the machine's accuracy class (uniform within
    the budget, as the plant draws them)."""
    spec = s.machine.spec.sensors
    act = s.actuators
    arm = act.moment_arms(s.q)
    N, n = s.q.shape
    S = np.zeros((N, n, 4 * act.n))
    for i in range(act.n):
        j = act.joint_index[i]
        S[:, j, 4 * i] = act.area_head[i] * arm[:, i]          # head offset
        S[:, j, 4 * i + 1] = -act.area_rod[i] * arm[:, i]      # rod offset
        S[:, j, 4 * i + 2] = act.area_head[i] * s.p_head[:, i] * arm[:, i]   # head gain
        S[:, j, 4 * i + 3] = -act.area_rod[i] * s.p_rod[:, i] * arm[:, i]    # rod gain
    acc = float(spec.pressure_accuracy)
    fs = float(spec.pressure_range)
    var = np.tile([(acc * fs) ** 2 / 12.0] * 2 + [acc**2 / 12.0] * 2, act.n)
    return S, var


def identify_samples(s: Samples, model: str, *, offsets: bool | None = None,
                     qd_static: float = 0.01, qdd_static: float = 0.05,
                     v_moving: float = 0.0, calibration: bool = True,
                     limit_margin: float = 0.05, hold_cluster: bool = True) -> Identification:
    """Identify ``model`` (one of ``MODELS``) from a run.

    Static models use the samples that pass :func:`static_mask` (``qd_static`` rad/s,
    ``qdd_static`` rad/s^2); the dynamic ones use all samples but, where ``v_moving`` > 0,
    drop the equations of joints whose actuator moves slower than ``v_moving`` (m/s):
    there the seal friction is anywhere within its static band. ``offsets`` defaults to
    True for the dynamic models (transducer offsets are then fitted and not confused with
    the first moments). Samples within ``limit_margin`` (fraction of the range) of a joint
    limit are dropped. ``calibration``: add the transducer accuracy class to ``std``.

    Robust standard errors: the static models' clusters are the holds
    (:func:`~hydrohaptic.estimation.identification.hold_clusters`). The dynamic ones, with
    ``hold_cluster`` and at least ``MIN_CYCLES`` holds (static by ``qd_static``,
    ``qdd_static``) in the run, cluster by move-hold cycle
    (:func:`~hydrohaptic.estimation.identification.cycle_clusters`; a stop-and-go
    excitation such as ``--input excite``); otherwise they use time blocks of the automatic
    length of their scores, each hold one cluster of its own. ``extra["se_unit"]`` says
    which ("hold", "cycle", "block" or "sample") and ``extra["se_units"]`` how many.
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {', '.join(MODELS)}; got {model!r}")
    if offsets is None:
        offsets = model not in STATIC_MODELS
    tau = s.joint_torques()
    m = s.machine
    span = m.upper - m.lower
    # away from the joint limits (end cushions and limit constraints are not in the model)
    sel = np.all((s.q > m.lower + limit_margin * span) & (s.q < m.upper - limit_margin * span)
                 | (span > 6.0), axis=1)
    if model in STATIC_MODELS:
        sel &= static_mask(s.qd, s.qdd, qd_static, qdd_static)
        if sel.sum() < 10:
            raise ValueError(f"only {int(sel.sum())} static samples (|qd| < {qd_static} rad/s, "
                             f"|qdd| < {qdd_static} rad/s^2): the run never holds still")
    rows = None
    if v_moving > 0.0 and model not in STATIC_MODELS:
        v = s.actuators.moment_arms(s.q) * s.qd[:, s.actuators.joint_index]
        rows = np.ones_like(s.q, dtype=bool)
        rows[:, s.actuators.joint_index] = np.abs(v) >= v_moving
        rows = rows[sel]
    cal = var = None
    if calibration:
        cal, var = calibration_sensitivity(s)
        cal = cal[sel]
    # robust standard errors: a hold is one cluster of the static fits (its seal friction
    # is one draw from the static band); the dynamic fits use blocks of the automatic
    # (Andrews) length of their scores
    clusters = holds = None
    se_unit = "sample"
    if model in STATIC_MODELS:
        clusters = hold_clusters(s.t[sel], s.q[sel])
        se_unit = "hold"
    elif hold_cluster:
        st = static_mask(s.qd[sel], s.qdd[sel], qd_static, qdd_static)
        hold_id = hold_clusters(s.t[sel][st], s.q[sel][st])
        t_st = s.t[sel][st]
        # hold ids count up in time order: a hold starts where the id changes
        hold_t0 = t_st[np.r_[True, np.diff(hold_id) != 0]] if t_st.size else t_st
        if hold_t0.size >= MIN_CYCLES:
            # stop-and-go data: a move-hold cycle is the independent unit
            clusters = cycle_clusters(s.t[sel], hold_t0)
            se_unit = "cycle"
        else:
            holds = np.full(int(sel.sum()), -1, dtype=np.int64)
            holds[st] = hold_id
            se_unit = "block"
    ident = identify_torques(s.machine, model, s.q[sel], s.qd[sel], s.qdd[sel], tau[sel],
                             s.actuators, offsets, t=s.t[sel], calibration=cal,
                             calibration_var=var, rows=rows, cluster=clusters, holds=holds)
    ident.extra.update({"se_unit": se_unit,
                        "se_units": int(np.unique(clusters).size) if clusters is not None
                        else ident.extra.get("se_clusters"),
                        "static_samples": int(sel.sum()) if model in STATIC_MODELS else None,
                        "qd_static": qd_static, "qdd_static": qdd_static,
                        "v_moving": v_moving})
    return ident


def requantise_moving(q: FloatArray, q_smooth: FloatArray, moving: np.ndarray, res: float,
                      rng: np.random.Generator) -> FloatArray:
    """Angles as a re-run of the path would record them: quantised afresh where moving.

    On each stretch of consecutive ``moving`` samples of a joint a grid phase ``phi`` is
    drawn uniform in (-res/2, res/2) and the angle becomes ``res round((q_smooth + phi) /
    res) - phi``: the smooth path read by an encoder whose counts sit ``phi`` further on,
    i.e. a path shifted by a fraction of a count. Samples that are not ``moving`` keep
    ``q``.

    Parameters
    ----------
    q : (N, n) array
        Recorded angles, rad.
    q_smooth : (N, n) array
        The path without the quantisation (e.g. :func:`~hydrohaptic.estimation.filters.
        zero_phase_lowpass` of ``q``), rad.
    moving : (N, n) bool array
        Where each joint moves (the counts' phase is not fixed from one run to the next).
    res : float
        Encoder resolution (one count), rad.
    rng : numpy.random.Generator

    Returns
    -------
    (N, n) array
        A new array; ``q`` is not changed.
    """
    out = np.array(q, dtype=float)
    if not (math.isfinite(res) and res > 0.0):
        raise ValueError(f"res: encoder resolution must be finite and > 0 rad, got {res!r}")
    if out.ndim != 2:
        raise ValueError(f"q: need an (N, n) array, got shape {out.shape}")
    for name, a in (("q_smooth", q_smooth), ("moving", moving)):
        if np.shape(a) != out.shape:
            raise ValueError(f"{name}: need shape {out.shape} (that of q), got "
                             f"{np.shape(a)}")
    for j in range(out.shape[1]):
        mv = np.asarray(moving[:, j], dtype=bool)
        if not mv.any():
            continue
        starts = mv & ~np.concatenate(([False], mv[:-1]))
        stretch = np.cumsum(starts)[mv] - 1
        phi = rng.uniform(-0.5, 0.5, int(starts.sum()))[stretch] * res
        out[mv, j] = np.floor((q_smooth[mv, j] + phi) / res + 0.5) * res - phi
    return out


def noise_std(s: Samples, model: str, *, draws: int = 20, seed: int = 0, f_c: float = 5.0,
              **identify_kwargs: Any) -> FloatArray:
    """Standard errors of ``model``'s parameters from the sensors' declared errors alone
    (measurement uncertainty, "type B"), by Monte Carlo propagation through the whole
    identification.

    Each of ``draws`` copies of the run gets fresh errors as the machine's ``[sensors]``
    block declares them: per transducer an offset and a gain error uniform within the
    accuracy class (as :func:`calibration_sensitivity` assumes), white noise
    (``pressure_noise`` FS) plus the ADC's quantisation (LSB / sqrt 12, dithered by that
    noise) on every pressure sample, the encoders' white noise (``encoder_noise``) on
    every angle, and the encoders' quantisation re-drawn where the joint moves
    (:func:`requantise_moving`); rates and accelerations are re-derived with the
    zero-phase filter (cut-off ``f_c``, Hz, as the log's), and the copy is identified
    with :func:`identify_samples` (``identify_kwargs``). The standard deviation of the
    estimates over the copies is what re-running the same trajectory with other noise
    seeds would give, to first order in the errors; unlike the robust ``std`` it leaves
    out the model error (friction, unmodelled dynamics), which is the same in every such
    re-run.

    Quantisation is a fixed function of the angle, but a re-run does not pass the same
    angles: the sensors' errors move the tracked path by a fraction of a count (20
    re-runs of one ``excite`` path on ``excavator-20t``: 0.17 mrad RMS between runs
    against the 0.38 mrad count). Where a joint moves, the copy is therefore quantised
    afresh with a random grid phase per moving stretch; where it is still (holds, which
    mostly settle on the same count), the recorded angle is kept. Propagated as white
    noise of resolution / sqrt 12 on every sample instead, quantisation made the boom's
    terms 3-4x the spread over re-runs; left out, the inertia terms of ``dynamic`` came
    out at 0.57-0.65x (docs/estimation.md).

    Parameters
    ----------
    s : Samples
    model : str
    draws : int
        Monte Carlo copies (>= 2).
    seed : int
        Seed of the drawn errors.
    f_c : float
        Cut-off of the zero-phase derivative filter, Hz.

    Returns
    -------
    (p,) array
        Standard deviation per parameter, in the parameters' units.
    """
    if draws < 2:
        raise ValueError(f"draws must be >= 2, got {draws!r}")
    spec = s.machine.spec.sensors
    rng = np.random.default_rng(seed)
    fs = float(spec.pressure_range)
    acc = float(spec.pressure_accuracy)
    sig_p = math.hypot(float(spec.pressure_noise) * fs,
                       fs / 2 ** int(spec.pressure_bits) / math.sqrt(12.0))
    sig_q = float(spec.encoder_noise)
    res = float(spec.encoder_resolution)
    dt = float(np.median(np.diff(s.t)))
    N, n_a = s.p_head.shape
    q_smooth = zero_phase_lowpass(s.q, dt, f_c)
    moving = np.abs(s.qd) > res * f_c  # one count per 1 / f_c (0.2 s at 5 Hz)
    kw = {"calibration": False, **identify_kwargs}
    est = []
    for _ in range(draws):
        off = rng.uniform(-0.5, 0.5, (2, n_a)) * acc * fs
        gain = rng.uniform(-0.5, 0.5, (2, n_a)) * acc
        ph = s.p_head * (1.0 + gain[0]) + off[0] + sig_p * rng.standard_normal((N, n_a))
        pr = s.p_rod * (1.0 + gain[1]) + off[1] + sig_p * rng.standard_normal((N, n_a))
        noise = sig_q * rng.standard_normal(s.q.shape) if sig_q > 0.0 else 0.0
        # the encoder reads the noisy angle: noise before the quantiser, moving or not
        q = requantise_moving(s.q + noise, q_smooth + noise, moving, res, rng)
        qd, qdd = zero_phase_derivatives(q, dt, f_c=f_c)
        copy = replace(s, q=q, p_head=ph, p_rod=pr, qd=qd, qdd=qdd)
        est.append(identify_samples(copy, model, **kw).params)
    return np.asarray(np.std(np.array(est), axis=0, ddof=1), dtype=float)


# --------------------------------------------------------------------------- estimation


@dataclass
class Estimate:
    """Endpoint force estimate of a run.

    Attributes
    ----------
    t : (N,) array, s
    F_end_B : (N, 3) array, N
    tau_ext : (N, n) array, N m
    force_offset : (n_a,) array
        Tare (N) removed from each actuator's force.
    at_end_stop : (N,) bool array
        Samples with a cylinder in its end cushion or at its stop (:func:`end_stop_mask`):
        those forces are not in the model, so there ``F_end_B`` is NaN rather than a
        phantom contact.
    """

    t: FloatArray
    F_end_B: FloatArray
    tau_ext: FloatArray
    force_offset: FloatArray
    at_end_stop: np.ndarray | None = None


#: Points of the cylinder-length tables of the end-stop test.
END_STOP_TABLE_POINTS = 401


@dataclass(frozen=True)
class EndStopTable:
    """A cylinder's stroke position over its joint's range, for the end-stop test.

    Attributes
    ----------
    name : str
    joint : int
        Index of the driven joint.
    q : (401,) array
        Joint angles, rad, lower to upper limit.
    x : (401,) array
        Stroke position (length less the retracted length) at ``q``, m, from the exact
        geometry (four-bar included).
    stroke, cushion : float
        Stroke and end-cushion length, m.
    """

    name: str
    joint: int
    q: FloatArray
    x: FloatArray
    stroke: float
    cushion: float

    def near_end(self, q_j: FloatArray | float, margin: float) -> np.ndarray:
        """Whether the cylinder is within ``cushion + margin`` (m) of either end at joint
        angle(s) ``q_j`` (rad)."""
        x = np.interp(q_j, self.q, self.x)
        band = self.cushion + margin
        return np.asarray((x < band) | (x > self.stroke - band))


def end_stop_tables(machine: Machine) -> list[EndStopTable]:
    """:class:`EndStopTable` of every cylinder of ``machine``."""
    cushion = float(machine.spec.hydraulics.cushion_length)
    out = []
    for name, geo in machine.cylinders.items():
        j = int(geo.joint_index)
        qs = np.linspace(machine.lower[j], machine.upper[j], END_STOP_TABLE_POINTS)
        lengths = np.array([geo.length(float(qk)) for qk in qs])
        out.append(EndStopTable(name, j, qs, lengths - geo.length_min,
                                float(geo.spec.stroke), cushion))
    return out


def end_stop_mask(s: Samples, margin: float = 0.005) -> np.ndarray:
    """Samples (N,) where a cylinder is in its end-of-stroke cushion or at its end stop:
    within ``cushion_length + margin`` (m) of either end. There the cushion's damping and
    the stop's reaction act on the arm, forces the model does not have.

    Cylinder lengths come from a 401-point table of the exact geometry (four-bar included)
    over each driven joint's range (:func:`end_stop_tables`)."""
    near = np.zeros(len(s.t), dtype=bool)
    for tab in end_stop_tables(s.machine):
        near |= tab.near_end(s.q[:, tab.joint], margin)
    return near


def friction_band(machine: Machine, actuators: Actuators,
                  ident: Identification | None = None) -> FloatArray:
    """Each actuator's static friction band ``F_s`` (N) for :func:`friction_weights`: the
    identified Coulomb force where the model has a positive one, else the machine
    description's, else 1 (equal for all when neither is known)."""
    band = np.ones(actuators.n)
    spec = {c.name: c for c in machine.spec.cylinders}
    for i, name in enumerate(actuators.names):
        key = f"{name}.F_c"
        if ident is not None and key in ident.names and ident.params[ident.names.index(key)] > 0:
            band[i] = float(ident.params[ident.names.index(key)])
        elif name in spec and spec[name].friction_coulomb > 0:
            band[i] = float(spec[name].friction_coulomb)
    return band


def friction_weights(s: Samples, ident: Identification | None = None) -> FloatArray:
    """Weights (N, n) of the joint equations of the force solve: ``1 / (F_s dl/dq)^2``.

    At rest a cylinder's seal friction is anywhere within its static band ``+-F_s`` (the
    model cannot know where), so joint j's external-torque error is about ``F_s`` times
    its moment arm: joints driven through short arms are trusted more. ``F_s``:
    :func:`friction_band`. Joints without an actuator get 1.
    """
    act = s.actuators
    arm = np.abs(act.moment_arms(s.q))
    band = friction_band(s.machine, act, ident)
    W = np.ones(s.q.shape)
    sd = np.maximum(arm * band, 1e-9 * float(np.max(arm * band)) + 1e-300)
    W[:, act.joint_index] = 1.0 / sd**2
    return W


def estimate_samples(s: Samples, ident: Identification, *, tare_s: float = 0.2,
                     method: str = "point", weights: str | None = "friction",
                     end_margin: float = 0.005) -> Estimate:
    """Endpoint force (base frame, N) from the run's pressures with an identified model.

    ``tare_s`` > 0: the first ``tare_s`` seconds are taken as contact-free and each
    actuator's mean force residual there becomes its offset for the run (replacing any
    identified offsets); 0 keeps the identified offsets. ``method``: see
    :func:`~hydrohaptic.estimation.endpoint.endpoint_force`; ``weights="friction"`` weights
    the joint equations by :func:`friction_weights` (None: unweighted). Samples with a
    cylinder within its cushion plus ``end_margin`` (m) of an end (:func:`end_stop_mask`)
    get NaN: cushion and stop push back with forces the model does not have (seen: a 95 kN
    phantom contact under ``--input steps``).
    """
    if weights not in (None, "friction"):
        raise ValueError(f"weights must be None or 'friction', got {weights!r}")
    if ident.machine != s.machine.name:
        raise ValueError(f"parameters are for machine {ident.machine!r}, the log is of "
                         f"{s.machine.name!r}")
    if tuple(ident.actuator_names) and tuple(ident.actuator_names) != s.actuators.names:
        raise ValueError(f"parameters are for actuators {list(ident.actuator_names)}, the log "
                         f"has {list(s.actuators.names)}")
    from hydrohaptic.estimation.identified_force import check_identification

    check_identification(s.machine, ident)  # names of the model on this machine, finite
    act = s.actuators
    arm = act.moment_arms(s.q)
    F_act = s.actuator_forces()
    tau_model = ident.torque(s.machine, s.q, s.qd, s.qdd, act, with_offsets=tare_s <= 0.0)
    offset = np.zeros(act.n)
    if tare_s > 0.0:
        win = s.t - s.t[0] <= tare_s
        if win.sum() < 1:
            raise ValueError(f"no samples in the first {tare_s} s for the tare")
        # per-actuator force residual: (F_act arm - tau_model_j) / arm, on the driving joint
        for i in range(act.n):
            j = act.joint_index[i]
            offset[i] = float(np.mean(F_act[win, i] - tau_model[win, j] / arm[win, i]))
    tau_act = act.torque_from_force(F_act - offset, arm, s.machine.n)
    tau_ext = external_torque(tau_model, tau_act)
    W = friction_weights(s, ident) if weights == "friction" else None
    F = endpoint_force(s.machine, s.q, tau_ext, method=method, weights=W)
    at_end = end_stop_mask(s, end_margin)
    F = np.asarray(F, dtype=float).copy()
    F[at_end] = np.nan
    return Estimate(s.t, F, tau_ext, offset, at_end)


def error_summary(est: Estimate, F_true_B: FloatArray, contact_threshold: float = 1000.0,
                  settle_s: float = 0.5) -> dict[str, Any]:
    """RMS and max error of ``|F_est - F_true|`` (N): all samples, in contact
    (``|F_true| >= contact_threshold`` N), in steady contact (``settle_s`` s after the
    onset) and free; per-axis RMS in contact; peak force."""
    ok = np.all(np.isfinite(est.F_end_B), axis=1)  # end-stop samples carry NaN
    err = (est.F_end_B - F_true_B)[ok]
    e = np.linalg.norm(err, axis=1)
    mag = np.linalg.norm(F_true_B, axis=1)[ok]
    t_ok = est.t[ok]
    c = mag >= contact_threshold

    def rms(x: FloatArray) -> float | None:
        return float(np.sqrt(np.mean(x**2))) if x.size else None

    peak = float(mag.max()) if mag.size else 0.0
    rc = rms(e[c])
    # steady contact: in contact for at least settle_s (the impact transient left out)
    steady = np.zeros_like(c)
    since = -np.inf
    for k in range(len(c)):
        if c[k] and (k == 0 or not c[k - 1]):
            since = t_ok[k]
        steady[k] = c[k] and t_ok[k] - since >= settle_s
    rs = rms(e[steady])
    return {
        "rms_error_N": rms(e),
        "rms_error_contact_N": rc,
        "rms_error_steady_contact_N": rs,
        "steady_contact_peak_force_N": float(mag[steady].max()) if steady.any() else None,
        "rms_error_free_N": rms(e[~c]),
        "rms_error_contact_xyz_N": [rms(err[c, k]) for k in range(3)] if c.any() else None,
        "max_error_N": float(e.max()) if e.size else None,
        "peak_force_N": peak,
        "rms_error_contact_pct_of_peak": (100.0 * rc / peak) if rc is not None and peak > 0
        else None,
        "contact_samples": int(c.sum()),
        "samples": int(len(e)),
        "end_stop_samples": int((~ok).sum()),
        "contact_threshold_N": contact_threshold,
    }


def finite_or_none(x: float) -> float | None:
    """JSON-safe float."""
    return float(x) if math.isfinite(x) else None
