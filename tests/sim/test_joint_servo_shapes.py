"""Arrays of the wrong length to the compiled inverse flow model and excite input
(``sim.joint_servo``): the kernels do not check their indices, so a short joint-angle, rate
or pressure array gave a valve command from the memory after it (the reference raises
IndexError). They must get the reference's behaviour: its error, or with longer arrays
its commands.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.sim import Plant
from hydrohaptic.sim.inputs import (
    joint_rate_to_valve,
    joint_rate_to_valve_reference,
    make_input,
)


@pytest.fixture(scope="module")
def plant() -> Plant:
    return Plant(hh.load_machine("excavator-20t"))


def _outcome(fn: object, *args: object, **kwargs: object) -> object:
    try:
        return fn(*args, **kwargs)  # type: ignore[operator]
    except Exception as exc:  # noqa: BLE001 - the error is the outcome compared
        return type(exc)


@pytest.mark.parametrize("short", ["q", "qd", "p_head", "p_rod"])
def test_a_short_array_gets_the_reference_s_error(plant: Plant, short: str) -> None:
    n, nv = plant.machine.n, plant.n_valves
    arrays = {"q": np.asarray(plant.measurement.q, dtype=float), "qd": np.full(n, 0.1),
              "p_head": np.full(nv, 1.2e7), "p_rod": np.full(nv, 0.8e7)}
    arrays[short] = arrays[short][:-1]  # the last joint's or valve's entry missing
    args = (plant, arrays["q"], arrays["qd"])
    kwargs = {"overlap": True, "p_head": arrays["p_head"], "p_rod": arrays["p_rod"]}
    assert _outcome(joint_rate_to_valve_reference, *args, **kwargs) is IndexError
    assert _outcome(joint_rate_to_valve, *args, **kwargs) is IndexError


def test_longer_arrays_give_the_reference_s_commands(plant: Plant) -> None:
    n, nv = plant.machine.n, plant.n_valves
    q = np.append(np.asarray(plant.measurement.q, dtype=float), 9.0)
    qd = np.append(np.linspace(-0.2, 0.3, n), 9.0)
    ph, pr = np.full(nv + 2, 1.2e7), np.full(nv + 2, 0.8e7)
    u = joint_rate_to_valve(plant, q, qd, overlap=True, p_head=ph, p_rod=pr)
    np.testing.assert_array_equal(
        u, joint_rate_to_valve_reference(plant, q, qd, overlap=True, p_head=ph, p_rod=pr))
    assert np.abs(u).max() > 0.0


@pytest.mark.parametrize("field", ["q", "p_head"])
@pytest.mark.parametrize("extra", [-1, 1])
def test_excite_with_another_machine_s_measurement_gets_the_reference_s_outcome(
        plant: Plant, field: str, extra: int) -> None:
    excite = make_input("excite", plant, 10.0, seed=0)
    assert hasattr(excite, "reference")  # the compiled path is the one under test
    meas = plant.measurement
    v = np.asarray(getattr(meas, field), dtype=float)
    v = v[:extra] if extra < 0 else np.append(v, np.zeros(extra))
    bad = dataclasses.replace(meas, **{field: v})
    ref, got = _outcome(excite.reference, 5.0, bad), _outcome(excite, 5.0, bad)
    if isinstance(ref, np.ndarray):  # a longer pressure array: the first entries read
        assert field == "p_head" and extra > 0
        np.testing.assert_array_equal(got, ref)
    else:
        assert isinstance(ref, type) and issubclass(ref, Exception)
        assert got is ref
