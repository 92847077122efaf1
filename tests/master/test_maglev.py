"""The programmable-impedance master and the common device model."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hydrohaptic.master import MaglevMaster, MasterDevice
from hydrohaptic.master.maglev import FLOTOR_MASS, FORCE_MAX, TRANSLATION_RANGE


def test_static_deflection_is_force_over_stiffness() -> None:
    dev = MaglevMaster(dof=3, stiffness=[400.0, 800.0, 1600.0], damping=10.0)
    s = dev.initial_state()
    for _ in range(3000):
        dev.step(s, [1.0, 1.0, -1.0], [0.0, 0.0, 0.0])
    assert s.x == pytest.approx([1 / 400, 1 / 800, -1 / 1600], rel=1e-4)
    assert s.t == pytest.approx(3.0)


def test_feedback_force_opposes_hand() -> None:
    dev = MaglevMaster(dof=3, stiffness=400.0, damping=10.0)
    s = dev.initial_state()
    for _ in range(3000):
        dev.step(s, [2.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert s.x[0] == pytest.approx(1.0 / 400, rel=1e-4)


def test_natural_frequency_follows_programmed_impedance() -> None:
    """Changing mass and stiffness at run time changes the oscillation period."""
    for m, k in ((0.6, 400.0), (2.4, 400.0), (0.6, 1600.0)):
        dev = MaglevMaster(dof=3, mass=m, stiffness=k, damping=0.0)
        s = dev.initial_state([2e-3, 0.0, 0.0])
        crossings = []
        prev = s.x[0]
        for i in range(4000):
            dev.step(s, [0.0] * 3, [0.0] * 3)
            if prev > 0.0 >= s.x[0]:
                crossings.append(i)
            prev = s.x[0]
        period = (crossings[2] - crossings[0]) * dev.dt / 2
        assert period == pytest.approx(2 * math.pi * math.sqrt(m / k), rel=0.02)


def test_six_dof_and_runtime_setters() -> None:
    dev = MaglevMaster(dof=6, stiffness=300.0, damping=5.0)
    assert dev.axis_names == ("x", "y", "z", "rx", "ry", "rz")
    assert dev.stiffness[3] == pytest.approx(0.3)
    dev.set_impedance(stiffness=[1.0] * 6)
    dev.set_stiffness_axis(2, 50.0)
    dev.set_stiffness_axis(2, float("nan"))
    assert dev.stiffness[2] == 50.0
    with pytest.raises(ValueError):
        dev.set_impedance(mass=0.1)  # below the flotor mass
    with pytest.raises(ValueError):
        dev.set_impedance(damping=-1.0)
    with pytest.raises(ValueError):
        MaglevMaster(dof=4)


def test_workspace_and_force_limits() -> None:
    dev = MaglevMaster(dof=3, stiffness=100.0, damping=1.0)
    s = dev.initial_state()
    for _ in range(200):
        dev.step(s, [100.0, -100.0, 0.0], [0.0, 0.0, 0.0])
    assert s.x[0] == TRANSLATION_RANGE and s.x[1] == -TRANSLATION_RANGE
    assert s.at_stop[:2] == [True, True]
    dev.step(s, [0.0, 0.0, 0.0], [1e3, 0.0, 0.0])
    assert s.saturated[0] and s.f_cmd[0] == -FORCE_MAX


def test_is_a_master_device() -> None:
    dev = MaglevMaster()
    assert isinstance(dev, MasterDevice)
    assert dev.mass == [FLOTOR_MASS] * 3
    assert dev.rate_hz == 1000.0 and dev.dt == 1e-3


bad = st.sampled_from([float("nan"), float("inf"), -float("inf")])
num = st.floats(-50, 50)


@settings(max_examples=60, deadline=None)
@given(f=st.lists(num, min_size=3, max_size=3), i=st.integers(0, 5), b=bad)
def test_bad_input_never_moves_the_handle(f: list[float], i: int, b: float) -> None:
    dev = MaglevMaster(dof=3, stiffness=300.0)
    s = dev.initial_state()
    f_hand, f_fb = list(f), [0.0, 0.0, 0.0]
    (f_hand if i < 3 else f_fb)[i % 3] = b
    dev.step(s, f_hand, f_fb)
    assert s.rejected == 1
    assert s.x == [0.0, 0.0, 0.0] and s.xd == [0.0, 0.0, 0.0]
    assert all(math.isfinite(v) for v in s.f_cmd)
