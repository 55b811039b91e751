"""CondensedMPC on the discretised linear surge tank (seed section 4.2, eq. MPC problem)."""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.model import SURGE_TANK
from cloudapc.sdk import CondensedMPC, MPCSettings, blocking_matrix, discretise, linear_prediction

LIN = SURGE_TANK.linearise()
PHI, GAM = discretise(LIN.A, LIN.B, SURGE_TANK.dt)
S = MPCSettings(N_p=30, N_c=5, N_b=6, Q=(1e-3, 1.0), R=(0.5e-7, 0.5e-7), Psi=(1e7, 1e7))
F, H = linear_prediction(PHI, GAM, LIN.C, S.N_p)
G = H @ blocking_matrix(S.N_p, S.N_c, S.N_b, 2)
H_HOLD = H @ np.tile(np.eye(2), (S.N_p, 1))
Y_MIN = np.array([o.lo for o in SURGE_TANK.outputs])
Y_MAX = np.array([o.hi for o in SURGE_TANK.outputs])
P = SURGE_TANK


def make_mpc(y_max=Y_MAX) -> CondensedMPC:
    return CondensedMPC(S, P.u_min, P.u_max, P.du_max, Y_MIN, np.asarray(y_max, float), G)


def y_free(x: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    return np.tile(LIN.C @ LIN.x0, S.N_p) + F @ (x - LIN.x0) + H_HOLD @ (u_prev - LIN.u0)


def predicted(yf: np.ndarray, dU: np.ndarray) -> np.ndarray:
    return (yf + G @ dU).reshape(S.N_p, 2)


# -- the building blocks -----------------------------------------------------------------------

def test_blocking_matrix_structure():
    M = blocking_matrix(N_p=6, N_c=2, N_b=2, n_u=1)
    np.testing.assert_array_equal(M, [[1, 0], [1, 0], [1, 1], [1, 1], [1, 1], [1, 1]])
    M2 = blocking_matrix(N_p=4, N_c=2, N_b=2, n_u=2)
    assert M2.shape == (8, 4)
    E, Z = np.eye(2), np.zeros((2, 2))
    np.testing.assert_array_equal(M2, np.block([[E, Z], [E, Z], [E, E], [E, E]]))


def test_linear_prediction_equals_a_direct_simulation():
    rng = np.random.default_rng(3)
    Phi = rng.normal(size=(3, 3)) * 0.4
    Gam = rng.normal(size=(3, 2))
    C = rng.normal(size=(2, 3))
    N = 7
    Fm, Hm = linear_prediction(Phi, Gam, C, N)
    assert Fm.shape == (2 * N, 3) and Hm.shape == (2 * N, 2 * N)
    x0 = rng.normal(size=3)
    U = rng.normal(size=(N, 2))
    x, ys = x0.copy(), []
    for k in range(N):
        x = Phi @ x + Gam @ U[k]
        ys.append(C @ x)
    np.testing.assert_allclose(Fm @ x0 + Hm @ U.ravel(), np.concatenate(ys), rtol=1e-10,
                               atol=1e-12)


def test_blocked_prediction_equals_a_simulation_of_the_move_plan():
    rng = np.random.default_rng(4)
    dU = rng.normal(size=2 * S.N_c) * 20
    u_prev = LIN.u0 + np.array([30.0, -20.0])
    x = LIN.x0 + np.array([0.5, 0.01])
    Y = predicted(y_free(x, u_prev), dU)
    u = u_prev.copy()
    dx = x - LIN.x0
    for j in range(S.N_p):
        i = j // S.N_b
        if j % S.N_b == 0 and i < S.N_c:
            u = u + dU[2 * i:2 * i + 2]
        dx = PHI @ dx + GAM @ (u - LIN.u0)
        np.testing.assert_allclose(Y[j], LIN.x0 + dx, rtol=1e-10)


def test_settings_are_validated():
    with pytest.raises(ValueError):
        MPCSettings(N_p=10, N_c=3, N_b=4, Q=(1, 1), R=(1, 1), Psi=(1, 1))
    with pytest.raises(ValueError):
        MPCSettings(N_p=10, N_c=0, N_b=1, Q=(1, 1), R=(1, 1), Psi=(1, 1))
    with pytest.raises(ValueError):
        CondensedMPC(S, P.u_min, P.u_max, P.du_max, Y_MIN, Y_MAX, G[:, :4])


# -- the solution ------------------------------------------------------------------------------

@pytest.mark.parametrize(("r", "u_prev"), [
    ((19.0, 1.0), (600.0, 150.0)),     # far set-points, both directions
    ((3.5, 1.45), (1150.0, 50.0)),     # near the bounds
    ((10.0, 1.6), (600.0, 150.0)),
    ((10.0, 1.4), (1300.0, -50.0)),    # u_prev outside the bounds
])
def test_first_move_respects_rate_limits_and_bounds(r, u_prev):
    mpc = make_mpc()
    u_prev = np.array(u_prev)
    sol = mpc.solve(y_free(LIN.x0, u_prev), np.array(r), u_prev)
    assert sol.u.shape == (2,)
    assert np.all(np.abs(sol.u - u_prev) <= P.du_max + 1e-9), sol.u
    inside = (u_prev >= P.u_min) & (u_prev <= P.u_max)
    assert np.all((sol.u[inside] >= P.u_min[inside] - 1e-9)
                  & (sol.u[inside] <= P.u_max[inside] + 1e-9)), sol.u
    # outside its bounds, an input heads back towards them
    above, below = u_prev > P.u_max, u_prev < P.u_min
    assert np.all(sol.u[above] < u_prev[above]) and np.all(sol.u[below] > u_prev[below])


def test_far_set_point_uses_the_whole_rate_limit():
    mpc = make_mpc()
    u_prev = LIN.u0.copy()
    sol = mpc.solve(y_free(LIN.x0, u_prev), np.array([19.0, 1.0]), u_prev)
    assert sol.status == "solved"
    # more volume and less density: more water, at its full rate
    assert sol.u[1] == pytest.approx(u_prev[1] + 100.0, abs=1e-2)
    assert sol.u[0] > u_prev[0]


def test_soft_output_constraint_keeps_rho_under_its_bound():
    """A density set-point of 1.6 lies above rho_max = 1.5: predicted rho stays under 1.5."""
    u_prev = LIN.u0.copy()
    r = np.array([10.0, 1.6])
    yf = y_free(LIN.x0, u_prev)
    sol = make_mpc().solve(yf, r, u_prev)
    assert sol.status == "solved"
    rho = predicted(yf, sol.dU)[:, 1]
    assert rho.max() <= 1.5 + 1e-5
    assert rho.max() > 1.49          # it does go for the set-point, up to the bound
    # without the output bound the same problem would push rho past 1.5
    loose = make_mpc(y_max=[20.0, 3.0]).solve(yf, r, u_prev)
    assert predicted(yf, loose.dU)[:, 1].max() > 1.5 + 1e-3


def test_soft_output_constraint_holds_in_closed_loop():
    mpc = make_mpc()
    x, u_prev = LIN.x0.copy(), LIN.u0.copy()
    worst = 0.0
    for _ in range(150):
        yf = y_free(x, u_prev)
        sol = mpc.solve(yf, np.array([10.0, 1.6]), u_prev)
        worst = max(worst, predicted(yf, sol.dU)[:, 1].max())
        assert np.all(np.abs(sol.u - u_prev) <= P.du_max + 1e-9)
        x = LIN.x0 + PHI @ (x - LIN.x0) + GAM @ (sol.u - LIN.u0)
        u_prev = sol.u
    assert worst <= 1.5 + 1e-5
    assert x[1] == pytest.approx(1.5, abs=1e-3)


def test_at_the_set_point_the_move_is_zero():
    mpc = make_mpc()
    u_prev = LIN.u0.copy()
    sol = mpc.solve(y_free(LIN.x0, u_prev), LIN.C @ LIN.x0, u_prev)
    np.testing.assert_allclose(sol.u, u_prev, atol=1e-3)


def test_set_limits_tighten_the_first_move():
    mpc = make_mpc()
    mpc.set_limits(P.u_min, P.u_max, np.array([10.0, 10.0]))
    u_prev = LIN.u0.copy()
    sol = mpc.solve(y_free(LIN.x0, u_prev), np.array([19.0, 1.0]), u_prev)
    assert np.all(np.abs(sol.u - u_prev) <= 10.0 + 1e-9)
    assert np.max(np.abs(sol.u - u_prev)) == pytest.approx(10.0, abs=1e-3)


def test_a_jacobian_far_from_the_first_keeps_the_qp_solvable():
    """An NMPC relinearises: along an extreme state (the tank near empty) its G was some 1e3
    times the nominal one, and with the cost scale kept from the first G, P's moves' block
    reached 1e12 and DAQP refused the update (exit flag -1: the kit's ``unreachable`` check
    crashed nmpc on some real plants). The scale follows G, so the same move comes out of
    the QP whatever the G it was set up with."""
    x0, u0 = LIN.x0, LIN.u0 - np.array([100.0, 0.0])
    r = np.array([12.0, 1.45])
    big = G * 1e3
    moved = make_mpc()
    moved.update_model(big)
    fresh = CondensedMPC(S, P.u_min, P.u_max, P.du_max, Y_MIN, Y_MAX, big)
    yf = y_free(x0, u0)
    a, b = moved.solve(yf, r, u0), fresh.solve(yf, r, u0)
    assert a.status == b.status == "solved"
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)
    assert np.max(np.abs(np.diag(moved._cost.P))) <= 1.0 + 1e-9
