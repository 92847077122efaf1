"""The one inverse flow model: compiled kernels equal the reference equations."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.hydraulics import A_A, A_B, HAVE_NUMBA, K_V, KIND, KIND_MOTOR
from hydrohaptic.valve_flow import (
    ValveParams,
    cylinder_velocity,
    flow_ratio,
    flow_ratio_kernel,
    meter_in_drop,
    spool_stroke,
    spool_stroke_kernel,
    valve_command,
    valve_command_at_load,
    valve_command_at_load_kernel,
    valve_command_kernel,
)

NAN, INF = float("nan"), float("inf")
#: openings at the edges: inside the overlap (tiny), just under, at and past saturation
EDGE_OPENINGS = (0.0, 5e-324, 1e-300, 1e-12, 1e-3, 0.01, 0.19, 0.5, 1.0 - 2**-52, 1.0,
                 1.0 + 2**-52, 1.5, 1e3, 1e300)
SMOOTH = (0.0, 0.01, 0.3, 5.0)


def _valves(rng: np.random.Generator, n: int) -> list[ValveParams]:
    return [ValveParams(w=10 ** rng.uniform(-4, -1), x_max=10 ** rng.uniform(-3.5, -2),
                        dp_nominal=10 ** rng.uniform(5, 7.5), C_d=rng.uniform(0.5, 0.8),
                        rho=rng.uniform(800, 900),
                        u_deadband=float(rng.choice([0.0, 0.05, rng.uniform(0.0, 0.95)])))
            for _ in range(n)]


def _cases(rng: np.random.Generator, n: int):
    """(v, area_head, area_rod, valve, dp, smooth): random and at the edges."""
    for k, valve in enumerate(_valves(rng, n)):
        ah = rng.uniform(1e-3, 5e-2)
        ar = ah * rng.uniform(0.2, 0.95)
        dp = None if k % 3 == 0 else float(rng.choice([rng.uniform(-1e6, 3e7),
                                                        rng.uniform(0, 2e-3) * valve.dp_nominal]))
        dp_eff = valve.dp_nominal if dp is None else max(dp, 1e-3 * valve.dp_nominal)
        sign = 1.0 if rng.random() < 0.5 else -1.0
        area = ah if sign > 0 else ar
        if k % 2:  # an edge opening, hit through the rate that needs it
            a = EDGE_OPENINGS[k // 2 % len(EDGE_OPENINGS)]
            v = sign * a * valve.full_flow(dp_eff) / area
        else:
            v = sign * float(rng.normal() * 10 ** rng.uniform(-7, 1))
        yield v, ah, ar, valve, dp, SMOOTH[k % len(SMOOTH)]
    yield from ((v, 0.02, 0.01, ValveParams(w=0.01, u_deadband=0.05), dp, s)
                for v in (0.0, -0.0, NAN, INF, -INF, 1e-320, -1e-320)
                for dp in (None, 1e6) for s in (0.0, 0.01))


def test_kernels_equal_the_reference_exactly() -> None:
    rng = np.random.default_rng(7)
    n_sat = n_lap = 0
    for v, ah, ar, valve, dp, smooth in _cases(rng, 6000):
        dp_eff = valve.dp_nominal if dp is None else max(dp, 1e-3 * valve.dp_nominal)
        q_full = valve.full_flow(dp_eff)
        ref = valve_command(v, ah, ar, valve, dp, smooth=smooth)
        got = valve_command_kernel(v, ah, ar, q_full, valve.u_deadband, smooth)
        assert got == ref, (v, ah, ar, valve, dp, smooth)
        assert -1.0 <= got <= 1.0
        ratio = flow_ratio(v, ah, ar, valve, dp)
        assert flow_ratio_kernel(v, ah, ar, q_full) == ratio
        n_sat += abs(ref) == 1.0
        n_lap += 0.0 < abs(ref) <= valve.u_deadband + 1e-9
    assert n_sat > 300 and n_lap > 100  # both edges were reached


def test_saturation_and_overlap_edges() -> None:
    for u_db in (0.0, 0.05, 0.3, 0.7, 0.95):
        for smooth in SMOOTH:
            for a in EDGE_OPENINGS:
                ref = spool_stroke(a, u_db, smooth)
                assert spool_stroke_kernel(a, u_db, smooth) == ref
                assert 0.0 <= ref <= 1.0
            assert spool_stroke(1.0, u_db) == 1.0  # full opening: full stroke, exactly
            assert spool_stroke(1e-300, u_db) == pytest.approx(u_db)  # across the overlap
            assert spool_stroke(0.0, u_db, 0.01) == 0.0  # smoothed: none at rest
    v = ValveParams(w=0.01, u_deadband=0.05)
    # the exact inverse jumps over the overlap; cylinder_velocity undoes it
    assert valve_command(1e-9, 0.02, 0.01, v) == pytest.approx(0.05, abs=1e-6)
    assert valve_command(-1e-9, 0.02, 0.01, v) == pytest.approx(-0.05, abs=1e-6)
    for vc in (-0.3, -1e-4, 1e-4, 0.2):
        assert cylinder_velocity(valve_command(vc, 0.02, 0.01, v), 0.02, 0.01, v) == \
            pytest.approx(vc, rel=1e-12)


def test_load_kernel_equals_the_reference() -> None:
    """The at-load kernel cancels A_in algebraically: the same values to rounding."""
    rng = np.random.default_rng(8)
    p_s, p_t = 35e6, 0.3e6
    n_full = 0
    for v, ah, ar, valve, _, smooth in _cases(rng, 4000):
        ph, pr = (float(x) for x in rng.uniform(0.0, 40e6, 2))
        ref = valve_command_at_load(v, ah, ar, valve, ph, pr, p_s, p_t, smooth=smooth)
        got = valve_command_at_load_kernel(v, ah, ar, valve.k_v, ph, pr, p_s, p_t,
                                           valve.u_deadband, smooth)
        assert got == pytest.approx(ref, rel=1e-12, abs=1e-300), (v, ah, ar, ph, pr)
        n_full += abs(ref) == 1.0
        if v != 0.0 and math.isfinite(v):
            dp_in = meter_in_drop(v, ah, ar, ph, pr, p_s, p_t)
            if dp_in > 0.0:  # the single-edge inverse at that drop
                assert ref == pytest.approx(valve_command(v, ah, ar, valve.with_dp(dp_in),
                                                          smooth=smooth), rel=1e-12)
            else:
                assert ref == math.copysign(1.0, v)
    assert n_full > 100
    for bad in (NAN, INF):
        assert valve_command_at_load_kernel(0.1, 0.02, 0.01, 1e-6, bad, 0.0, p_s, p_t,
                                            0.05, 0.01) == 0.0
        assert valve_command_at_load(0.1, 0.02, 0.01, ValveParams(w=0.01), 0.0, bad, p_s,
                                     p_t) == 0.0


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_compiled_kernels_equal_their_python_form() -> None:
    rng = np.random.default_rng(9)
    for v, ah, ar, valve, _, smooth in _cases(rng, 2000):
        q_full = valve.full_flow()
        args = (v, ah, ar, q_full, valve.u_deadband, smooth)
        assert valve_command_kernel(*args) == valve_command_kernel.py_func(*args)
        ph, pr = (float(x) for x in rng.uniform(0.0, 40e6, 2))
        args2 = (v, ah, ar, valve.k_v, ph, pr, 35e6, 0.3e6, valve.u_deadband, smooth)
        assert valve_command_at_load_kernel(*args2) == \
            valve_command_at_load_kernel.py_func(*args2)


def test_open_loop_servo_uses_the_model(excavator: hh.Machine) -> None:
    """sim.inputs.joint_rate_to_valve is the reference model on the plant's valves."""
    from hydrohaptic.sim.inputs import OVERLAP_EPS, joint_rate_to_valve
    from hydrohaptic.sim.plant import Plant

    plant = Plant(excavator, env="none")
    hyd = excavator.spec.hydraulics
    p_s, p_t = excavator.spec.supply.p_working, excavator.spec.supply.p_tank
    rng = np.random.default_rng(10)
    for k in range(200):
        q = excavator.lower + (excavator.upper - excavator.lower) * rng.random(excavator.n)
        qd = rng.normal(size=excavator.n) * 10 ** rng.uniform(-4, 0.5)
        ph, pr = rng.uniform(0.0, 40e6, (2, plant.n_valves))
        overlap = k % 2 == 1
        loaded = k % 4 >= 2
        u = joint_rate_to_valve(plant, q, qd, overlap=overlap,
                                p_head=ph if loaded else None, p_rod=pr if loaded else None)
        for i, name in enumerate(plant.valve_names):
            P = plant.hyd.P[i]
            j = int(plant.hyd.joint_index[i])
            motor = P[KIND] == KIND_MOTOR
            v = qd[j] if motor else excavator.cylinders[name].moment_arm(q[j]) * qd[j]
            # the plant's valve as ValveParams: K_v = C_d w x_max sqrt(2/rho)
            valve = ValveParams(w=float(P[K_V]) / (0.61 * 5e-3 * math.sqrt(2.0 / 870.0)),
                                dp_nominal=hyd.pressure_drop_rated,
                                u_deadband=hyd.spool_overlap if overlap else 0.0)
            smooth = OVERLAP_EPS if overlap else 0.0
            if loaded and not motor:
                ref = valve_command_at_load(v, P[A_A], P[A_B], valve, ph[i], pr[i], p_s, p_t,
                                            smooth=smooth)
            else:
                ref = valve_command(v, P[A_A], P[A_B], valve, smooth=smooth)
            assert u[i] == pytest.approx(ref, rel=1e-12, abs=1e-15)
