"""The surge-tank plant model against the seed's section 4.1 (eqs. non-lin model, lin_model,
lin_model_ss), the RK4 integrator and the serialised CasADi function handed to vendors."""

from __future__ import annotations

import casadi
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cloudapc.model import PLANTS, SURGE_TANK, get_plant, rk4_step, simulate
from cloudapc.model.spec import plant_spec

#: A point away from the nominal one: v, rho / q_i, q_w / rho_i.
X1, U1, D1 = [8.0, 1.3], [500.0, 200.0], [1.7]


def hand_rhs(x, u, d, q_o=750.0):
    """eq. non-lin model written out by hand."""
    v, rho = x
    q_i, q_w = u
    (rho_i,) = d
    return np.array([q_i + q_w - q_o, (rho_i * q_i + q_w - rho * (q_i + q_w)) / v])


# -- nominal point and linearisation -----------------------------------------------------------

def test_nominal_point_is_the_seeds_operating_point():
    np.testing.assert_array_equal(SURGE_TANK.x_nominal, [10.0, 1.4])
    np.testing.assert_array_equal(SURGE_TANK.u_nominal, [600.0, 150.0])
    np.testing.assert_array_equal(SURGE_TANK.d_nominal, [1.5])
    assert SURGE_TANK.param_values == {"q_o": 750.0}
    assert SURGE_TANK.dt == 0.002
    np.testing.assert_array_equal(SURGE_TANK.du_max, [100.0, 100.0])


def test_nominal_point_is_an_equilibrium():
    xdot = SURGE_TANK.rhs(SURGE_TANK.x_nominal, SURGE_TANK.u_nominal, SURGE_TANK.d_nominal)
    np.testing.assert_allclose(xdot, [0.0, 0.0], atol=1e-12)


def test_linearisation_at_nominal_is_eq_lin_model_ss():
    lin = SURGE_TANK.linearise()
    np.testing.assert_allclose(lin.A, [[0.0, 0.0], [0.0, -75.0]], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lin.B, [[1.0, 1.0], [0.01, -0.04]], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lin.G_d, [[0.0], [60.0]], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(lin.C, np.eye(2))
    np.testing.assert_array_equal(lin.D, np.zeros((2, 2)))
    np.testing.assert_array_equal(lin.x0, [10.0, 1.4])
    np.testing.assert_array_equal(lin.u0, [600.0, 150.0])
    np.testing.assert_array_equal(lin.d0, [1.5])


def test_linearisation_at_a_non_nominal_point_follows_eq_lin_model():
    lin = SURGE_TANK.linearise(X1, U1, D1)
    v, rho = X1
    q_i, q_w = U1
    (rho_i,) = D1
    A = [[0.0, 0.0],
         [-(rho_i * q_i + q_w - rho * (q_i + q_w)) / v**2, -(q_i + q_w) / v]]
    B = [[1.0, 1.0], [(rho_i - rho) / v, (1.0 - rho) / v]]
    G = [[0.0], [q_i / v]]
    np.testing.assert_allclose(lin.A, A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lin.B, B, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lin.G_d, G, rtol=1e-12, atol=1e-12)


def test_linearisation_matches_finite_differences_of_rhs():
    lin = SURGE_TANK.linearise(X1, U1, D1)
    h = 1e-6
    f0 = SURGE_TANK.rhs(X1, U1, D1)
    for j in range(2):
        dx = np.array(X1)
        dx[j] += h * max(1.0, abs(dx[j]))
        col = (SURGE_TANK.rhs(dx, U1, D1) - f0) / (dx[j] - X1[j])
        np.testing.assert_allclose(lin.A[:, j], col, rtol=1e-5, atol=1e-6)


# -- the right-hand side ------------------------------------------------------------------------

def test_rhs_matches_hand_computed_equations():
    xdot = SURGE_TANK.rhs(X1, U1, D1)
    # vdot = 500 + 200 - 750; rhodot = (1.7*500 + 200 - 1.3*700) / 8 = 140 / 8
    np.testing.assert_allclose(xdot, [-50.0, 17.5], rtol=1e-12)
    np.testing.assert_allclose(xdot, hand_rhs(X1, U1, D1), rtol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_rhs_matches_hand_equations_at_random_points(seed):
    rng = np.random.default_rng(seed)
    x = [rng.uniform(3, 20), rng.uniform(1, 1.5)]
    u = [rng.uniform(300, 1200), rng.uniform(0, 750)]
    d = [rng.uniform(1, 2)]
    np.testing.assert_allclose(SURGE_TANK.rhs(x, u, d), hand_rhs(x, u, d), rtol=1e-12)


def test_with_input_gains_scales_the_water_flow():
    plant = SURGE_TANK.with_input_gains([1, 1.1])
    assert plant.input_gains == (1.0, 1.1)
    assert SURGE_TANK.input_gains is None  # the nominal model is untouched
    got = plant.rhs(X1, U1, D1)
    want = hand_rhs(X1, [U1[0], 1.1 * U1[1]], D1)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert not np.allclose(got, SURGE_TANK.rhs(X1, U1, D1))
    # at the nominal point the mismatched plant is no longer at rest: 600 + 165 - 750 = 15
    xdot = plant.rhs(SURGE_TANK.x_nominal, SURGE_TANK.u_nominal, SURGE_TANK.d_nominal)
    assert xdot[0] == pytest.approx(15.0)
    # and the CasADi function carries the gain too
    np.testing.assert_allclose(np.array(plant.casadi_rhs(X1, U1, D1)).ravel(), want, rtol=1e-12)


@pytest.mark.parametrize("gains", [[1.0], [1.0, 1.1, 1.0], [1.0, 0.0], [1.0, -1.0],
                                   [1.0, float("nan")], [float("inf"), 1.0]])
def test_with_input_gains_rejects_bad_gains(gains):
    with pytest.raises(ValueError):
        SURGE_TANK.with_input_gains(gains)


# -- RK4 ---------------------------------------------------------------------------------------

def _reference(x0, u, d, T):
    sol = solve_ivp(lambda t, x: SURGE_TANK.rhs(x, u, d), (0.0, T), x0, method="DOP853",
                    rtol=1e-13, atol=1e-13)
    assert sol.success
    return sol.y[:, -1]


def test_rk4_step_matches_solve_ivp_on_a_held_input():
    ref = _reference(X1, U1, D1, SURGE_TANK.dt)
    one = np.array(rk4_step(SURGE_TANK, X1, U1, D1, SURGE_TANK.dt))
    np.testing.assert_allclose(one, ref, rtol=1e-6)
    fine = np.array(rk4_step(SURGE_TANK, X1, U1, D1, SURGE_TANK.dt, substeps=20))
    np.testing.assert_allclose(fine, ref, rtol=1e-11, atol=1e-12)


def test_rk4_step_is_fourth_order():
    T = 0.02
    ref = _reference(X1, U1, D1, T)
    errs = [np.abs(np.array(rk4_step(SURGE_TANK, X1, U1, D1, T, substeps=n)) - ref)[1]
            for n in (16, 32, 64)]
    for coarse, fine in zip(errs, errs[1:], strict=False):
        assert 14.0 < coarse / fine < 18.5, errs


def test_rk4_step_keeps_nominal_equilibrium():
    x = rk4_step(SURGE_TANK, SURGE_TANK.x_nominal.tolist(), SURGE_TANK.u_nominal.tolist(),
                 SURGE_TANK.d_nominal.tolist(), SURGE_TANK.dt)
    np.testing.assert_allclose(x, [10.0, 1.4], atol=1e-12)


def test_simulate_chains_rk4_steps():
    u = np.array([[500.0, 200.0], [700.0, 100.0], [650.0, 50.0]])
    d = np.array([[1.7], [1.6], [1.5]])
    xs = simulate(SURGE_TANK, X1, u, d)
    assert xs.shape == (4, 2)
    x = list(X1)
    np.testing.assert_array_equal(xs[0], X1)
    for k in range(3):
        x = rk4_step(SURGE_TANK, x, u[k].tolist(), d[k].tolist(), SURGE_TANK.dt)
        np.testing.assert_allclose(xs[k + 1], x, rtol=1e-15)


# -- errors ------------------------------------------------------------------------------------

@pytest.mark.parametrize(("x", "u", "d"), [
    ([10.0], [600.0, 150.0], [1.5]),
    ([10.0, 1.4, 0.0], [600.0, 150.0], [1.5]),
    ([10.0, 1.4], [600.0], [1.5]),
    ([10.0, 1.4], [600.0, 150.0], [1.5, 1.5]),
    ([10.0, float("nan")], [600.0, 150.0], [1.5]),
    ([10.0, 1.4], [float("inf"), 150.0], [1.5]),
    ([10.0, 1.4], [600.0, 150.0], [float("-inf")]),
])
def test_rhs_rejects_bad_shapes_and_non_finite_values(x, u, d):
    with pytest.raises(ValueError):
        SURGE_TANK.rhs(x, u, d)


def test_linearise_rejects_bad_operating_points():
    with pytest.raises(ValueError):
        SURGE_TANK.linearise(x0=[10.0])
    with pytest.raises(ValueError):
        SURGE_TANK.linearise(u0=[600.0, float("nan")])


def test_simulate_rejects_bad_shapes():
    with pytest.raises(ValueError):
        simulate(SURGE_TANK, X1, np.zeros((3, 3)), np.zeros((3, 1)))
    with pytest.raises(ValueError):
        simulate(SURGE_TANK, X1, np.zeros((3, 2)), np.zeros((2, 1)))
    with pytest.raises(ValueError):
        simulate(SURGE_TANK, [1.0], np.zeros((3, 2)), np.zeros((3, 1)))


def test_get_plant_known_and_unknown():
    assert get_plant("surge-tank") is SURGE_TANK
    assert "surge-tank" in PLANTS
    with pytest.raises(ValueError, match="boiler") as exc:
        get_plant("boiler")
    assert "surge-tank" in str(exc.value)


def test_index_names_signals_and_rejects_unknown():
    assert SURGE_TANK.index("inputs", "q_w") == 1
    assert SURGE_TANK.index("outputs", "rho") == 1
    with pytest.raises(ValueError, match="q_x"):
        SURGE_TANK.index("inputs", "q_x")


# -- the serialised CasADi model a vendor receives ----------------------------------------------

def test_serialised_casadi_function_evaluates_like_rhs():
    spec = plant_spec(SURGE_TANK, [1e-3, 1.0])
    assert spec.nonlinear.format == "casadi-serialized"
    f = casadi.Function.deserialize(spec.nonlinear.function)
    assert f.n_in() == 3 and f.n_out() == 1
    rng = np.random.default_rng(7)
    for _ in range(10):
        x = [rng.uniform(3, 20), rng.uniform(1, 1.5)]
        u = [rng.uniform(300, 1200), rng.uniform(0, 750)]
        d = [rng.uniform(1, 2)]
        got = np.array(f(x, u, d)).ravel()
        np.testing.assert_allclose(got, SURGE_TANK.rhs(x, u, d), rtol=1e-12)


def test_plant_spec_carries_the_linear_model_and_refuses_the_mismatched_plant():
    spec = plant_spec(SURGE_TANK, [1e-3, 1.0])
    np.testing.assert_allclose(spec.linear.A, [[0, 0], [0, -75]], atol=1e-12)
    np.testing.assert_allclose(spec.linear.B, [[1, 1], [0.01, -0.04]], atol=1e-12)
    assert spec.rate_limits == (100.0, 100.0)
    assert spec.weights.W_e == (1e-3, 1.0)
    with pytest.raises(ValueError):
        plant_spec(SURGE_TANK.with_input_gains([1, 1.1]), [1e-3, 1.0])
    with pytest.raises(ValueError):
        plant_spec(SURGE_TANK, [1.0])
