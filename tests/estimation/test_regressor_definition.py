"""The planar regressors' one definition (:data:`hydrohaptic.dynamics.PLANAR_MODELS`): the
per-sample evaluator generated from it (the live estimator's) equals the batched one on
random samples for every model, and both equal pinocchio's RNEA."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import hydrohaptic as hh
from hydrohaptic import dynamics
from hydrohaptic.estimation import regressors
from hydrohaptic.estimation.endpoint import Actuators
from hydrohaptic.estimation.identification import identify_torques
from hydrohaptic.estimation.regressors import (
    MODELS,
    model_parameters,
    model_regressor,
    model_torque,
    parameter_names,
    sample_model_torque,
)
from hydrohaptic.model_check import pinocchio_model, random_states

PLANAR_MACHINES = ("excavator-20t", "log-loader-215")
CASES = [(name, model) for name in PLANAR_MACHINES for model in MODELS
         if model != "seed000" or name == "log-loader-215"]


@pytest.fixture(scope="module")
def machines() -> dict[str, hh.Machine]:
    return {name: hh.load_machine(name) for name in PLANAR_MACHINES}


def _per_sample(f, q, qd, qdd, arms, theta) -> np.ndarray:
    th = np.asarray(theta, dtype=float).tolist()
    return np.array([f(q[k].tolist(), qd[k].tolist(), qdd[k].tolist(), arms[k].tolist(), th)
                     for k in range(len(q))])


@pytest.mark.parametrize("offsets", [False, True])
@pytest.mark.parametrize(("name", "model"), CASES)
def test_per_sample_evaluator_equals_batched(machines, name, model, offsets):
    m = machines[name]
    act = Actuators.from_machine(m)
    q, qd, qdd = random_states(m, 300, seed=21)
    qd[:5] = 0.0  # at rest: the Coulomb term's zero crossing
    rng = np.random.default_rng(22)
    p = len(parameter_names(m, model, act, offsets))
    theta = rng.normal(size=p) * rng.choice([1.0, 1e3, 1e5], size=p)
    f = sample_model_torque(m, model, act, offsets)
    ref = model_torque(m, model, theta, q, qd, qdd, act, offsets)
    got = _per_sample(f, q, qd, qdd, act.moment_arms(q), theta)
    scale = np.abs(ref).max()
    assert scale > 0.0
    assert np.abs(got - ref).max() <= 1e-12 * scale
    # and the dense regressor is the same rows
    Y = model_regressor(m, model, q, qd, qdd, act, offsets)
    assert np.abs(Y @ theta - ref).max() <= 1e-12 * scale
    # a joint the model does not cover answers an exact zero
    covered = np.any(Y != 0.0, axis=(0, 2))
    assert np.all(got[:, ~covered] == 0.0)


@pytest.mark.parametrize("name", PLANAR_MACHINES)
@pytest.mark.parametrize("model", ["dynamic", "dynamic+friction"])
def test_dynamic_model_equals_pinocchio_rnea(machines, name, model):
    """The description's base parameters (friction zero): both evaluators give pinocchio's
    RNEA torques on the exported URDF, cabin at rest."""
    m = machines[name]
    pm, pd = pinocchio_model(m)
    act = Actuators.from_machine(m)
    q, qd, qdd = random_states(m, 200, seed=23)
    qd[:, 0] = qdd[:, 0] = 0.0
    planar = list(m.planar_index)
    theta = np.zeros(len(parameter_names(m, model, act)))
    beta = model_parameters(m, model)
    theta[: len(beta)] = beta
    ref = np.array([pin.rnea(pm, pd, q[k], qd[k], qdd[k]) for k in range(len(q))])[:, planar]
    batched = model_torque(m, model, theta, q, qd, qdd, act)[:, planar]
    per_sample = _per_sample(sample_model_torque(m, model, act), q, qd, qdd,
                             act.moment_arms(q), theta)[:, planar]
    scale = np.abs(ref).max()
    assert np.abs(batched - ref).max() < 1e-9 * scale
    assert np.abs(per_sample - ref).max() < 1e-9 * scale


@pytest.mark.parametrize(("name", "model"), [("excavator-20t", "gravity"),
                                             ("log-loader-215", "gravity"),
                                             ("log-loader-215", "seed000")])
def test_static_models_equal_pinocchio_gravity(machines, name, model):
    m = machines[name]
    pm, pd = pinocchio_model(m)
    q, _, _ = random_states(m, 200, seed=24)
    z = np.zeros_like(q)
    planar = list(m.planar_index)
    ref = np.array([pin.rnea(pm, pd, q[k], z[k], z[k]) for k in range(len(q))])[:, planar]
    theta = model_parameters(m, model)
    batched = model_torque(m, model, theta, q, z, z)[:, planar]
    per_sample = _per_sample(sample_model_torque(m, model), q, z, z, z[:, :0], theta)[:, planar]
    scale = np.abs(ref).max()
    assert np.abs(batched - ref).max() < 1e-9 * scale
    assert np.abs(per_sample - ref).max() < 1e-9 * scale


def test_a_model_is_one_definition(machines, monkeypatch):
    """A model added as one entry (gravity plus a viscous moment per link, in its absolute
    rate) is named, regressed, evaluated per sample and identified without another edit."""

    def columns(x: dynamics.PlanarState) -> list[dynamics.PlanarColumn]:
        return dynamics.PLANAR_MODELS["gravity"].columns(x) + [
            dynamics.PlanarColumn(i, "{joint}.d", x.w[i]) for i in range(x.k)]

    monkeypatch.setitem(dynamics.PLANAR_MODELS, "viscous",
                        dynamics.PlanarModel(columns, lambda arm: np.zeros(3 * len(arm.m))))
    monkeypatch.setitem(regressors.MODEL_SPECS, "viscous", regressors.ModelSpec("viscous"))
    m = machines["excavator-20t"]
    names = parameter_names(m, "viscous")
    assert names[6:] == ("boom.d", "stick.d", "bucket.d")
    q, qd, qdd = random_states(m, 300, seed=25)
    truth = np.r_[model_parameters(m, "gravity"), 2e4, 1e4, 5e3]
    tau = model_torque(m, "viscous", truth, q, qd, qdd)
    got = _per_sample(sample_model_torque(m, "viscous"), q, qd, qdd, q[:, :0], truth)
    assert np.abs(got - tau).max() <= 1e-12 * np.abs(tau).max()
    # the absolute rate of the stick brakes the stick and the boom alike
    Y = model_regressor(m, "viscous", q, qd, qdd)
    np.testing.assert_array_equal(Y[:, 1, 7], qd[:, 1] + qd[:, 2])
    np.testing.assert_array_equal(Y[:, 2, 7], Y[:, 1, 7])
    assert np.all(Y[:, 3, 7] == 0.0)
    res = identify_torques(m, "viscous", q, qd, qdd, tau)
    np.testing.assert_allclose(res.params, truth, rtol=1e-8)
