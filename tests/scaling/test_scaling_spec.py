"""The scaled plant spec: bounds on [0, 1], the model transformed, nothing physical left in it."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cloudapc.market.scaling import SCALED_UNIT, VendorScaling
from cloudapc.protocol import PlantSpec


def _spans(signals) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array([s.max - s.min for s in signals])


def _lows(signals) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array([s.min for s in signals])


def test_every_signal_lies_on_zero_one_with_its_nominal_inside(physical, scaling) -> None:
    v = scaling.spec
    for kind in ("states", "inputs", "outputs", "disturbances"):
        for p, s in zip(getattr(physical, kind), getattr(v, kind), strict=True):
            assert (s.name, s.min, s.max, s.unit, s.description) == (p.name, 0.0, 1.0,
                                                                     SCALED_UNIT, "")
            assert 0.0 < s.nominal < 1.0
            assert s.nominal == pytest.approx((p.nominal - p.min) / (p.max - p.min), rel=1e-15)
    # the surge tank: v 10 in [3, 20], q_i 600 in [300, 1200], rho_i 1.5 in [1, 2]
    assert v.states[0].nominal == pytest.approx(7 / 17)
    assert v.inputs[0].nominal == pytest.approx(1 / 3)
    assert v.disturbances[0].nominal == pytest.approx(0.5)


def test_time_stays_in_the_plant_time_unit_and_constants_are_withheld(physical, scaling) -> None:
    v = scaling.spec
    assert physical.parameters and v.parameters == ()          # q_o = 750 m3/h is not sent
    assert (v.time_unit, v.dt, v.min_bandwidth) == (physical.time_unit, physical.dt,
                                                   physical.min_bandwidth)
    assert (v.plant, v.output_states, v.protocol_version) == (
        physical.plant, physical.output_states, physical.protocol_version)
    assert physical.title and v.title == ""


def test_rate_limits_are_fractions_of_each_input_range(physical, scaling) -> None:
    np.testing.assert_allclose(scaling.spec.rate_limits, [100 / 900, 100 / 750], rtol=1e-15)


def test_linear_model_is_the_similarity_transform(physical, scaling) -> None:
    p, v = physical.linear, scaling.spec.linear
    S_x, S_u = np.diag(_spans(physical.states)), np.diag(_spans(physical.inputs))
    S_y, S_d = np.diag(_spans(physical.outputs)), np.diag(_spans(physical.disturbances))
    inv = np.linalg.inv
    for got, want in ((v.A, inv(S_x) @ np.array(p.A) @ S_x),
                      (v.B, inv(S_x) @ np.array(p.B) @ S_u),
                      (v.G_d, inv(S_x) @ np.array(p.G_d) @ S_d),
                      (v.C, inv(S_y) @ np.array(p.C) @ S_x),
                      (v.D, inv(S_y) @ np.array(p.D) @ S_u)):
        np.testing.assert_allclose(np.array(got), want, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(np.array(v.C), np.eye(2))      # y~ = x~ exactly, as y = x
    # the surge tank's scaled B: [[900, 750] / 17, [0.01 * 900, -0.04 * 750] / 0.5]
    np.testing.assert_allclose(np.array(v.B), [[900 / 17, 750 / 17], [18.0, -60.0]], rtol=1e-14)
    for got, want, sig in ((v.x0, p.x0, physical.states), (v.u0, p.u0, physical.inputs),
                           (v.d0, p.d0, physical.disturbances)):
        np.testing.assert_allclose(got, (np.array(want) - _lows(sig)) / _spans(sig), rtol=1e-15)


def test_weights_leave_the_index_unchanged(physical, scaling) -> None:
    rng = np.random.default_rng(7)
    S_y, S_u = _spans(physical.outputs), _spans(physical.inputs)
    w, ws = physical.weights, scaling.spec.weights
    for _ in range(20):
        e, du = rng.normal(size=2) * S_y / 10, rng.normal(size=2) * 50.0
        index = np.dot(w.W_e, e ** 2) + np.dot(w.W_u, du ** 2)
        scaled = np.dot(ws.W_e, (e / S_y) ** 2) + np.dot(ws.W_u, (du / S_u) ** 2)
        assert scaled == pytest.approx(index, rel=1e-13)
    assert ws.price == w.price


def test_the_wrapped_model_function_agrees_with_the_physical_one(physical, scaling) -> None:
    f = ca.Function.deserialize(physical.nonlinear.function)
    g = ca.Function.deserialize(scaling.spec.nonlinear.function)
    assert (g.name_in(), g.name_out()) == (["x", "u", "d"], ["xdot"])
    rng = np.random.default_rng(3)
    lo = {k: _lows(getattr(physical, k)) for k in ("states", "inputs", "disturbances")}
    span = {k: _spans(getattr(physical, k)) for k in ("states", "inputs", "disturbances")}
    for _ in range(50):
        xs, us, ds = (rng.uniform(size=len(lo[k])) for k in ("states", "inputs", "disturbances"))
        x, u, d = (lo[k] + span[k] * s for k, s in
                   (("states", xs), ("inputs", us), ("disturbances", ds)))
        want = np.array(f(x, u, d)).ravel() / span["states"]
        np.testing.assert_allclose(np.array(g(xs, us, ds)).ravel(), want, rtol=1e-12,
                                   atol=1e-12)


def test_the_scaled_linear_model_is_the_scaled_function_linearised(scaling) -> None:
    v = scaling.spec
    g = ca.Function.deserialize(v.nonlinear.function)
    x, u, d = ca.SX.sym("x", 2), ca.SX.sym("u", 2), ca.SX.sym("d", 1)
    out = g(x, u, d)
    jac = ca.Function("j", [x, u, d], [ca.jacobian(out, x), ca.jacobian(out, u),
                                       ca.jacobian(out, d)])
    A, B, G = (np.array(m) for m in jac(v.linear.x0, v.linear.u0, v.linear.d0))
    for got, want in ((A, v.linear.A), (B, v.linear.B), (G, v.linear.G_d)):
        np.testing.assert_allclose(got, np.array(want), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.array(g(v.linear.x0, v.linear.u0, v.linear.d0)).ravel(),
                               0.0, atol=1e-12)   # the nominal point is still an equilibrium


def test_a_vendor_cannot_refine_the_spec_back(scaling) -> None:
    """The scaled spec is a valid spec on its own, and only the spec it was made for passes."""
    assert PlantSpec.model_validate_json(scaling.spec.model_dump_json()) == scaling.spec
    assert scaling.vendor_spec(scaling.physical) is scaling.spec
    with pytest.raises(ValueError, match="another spec"):
        scaling.vendor_spec(scaling.spec)


def test_a_signal_without_range_cannot_be_scaled(physical) -> None:
    flat = physical.inputs[1].model_copy(update={"min": 150.0, "max": 150.0})
    spec = physical.model_copy(update={"inputs": (physical.inputs[0], flat)})
    with pytest.raises(ValueError, match="input 'q_w' has bounds \\[150.0, 150.0\\]"):
        VendorScaling.of(spec)
