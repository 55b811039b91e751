"""The Kalman observer on the input-disturbance-augmented model (eqs. ss_aug..observer2)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from cloudapc.model import SURGE_TANK
from cloudapc.sdk import KalmanObserver, augment, discretise, kalman_gain

LIN = SURGE_TANK.linearise()
PHI, GAM = discretise(LIN.A, LIN.B, SURGE_TANK.dt)
Q_W = np.eye(2)
R_N = 1e-5 * np.eye(2)


def test_augment_is_eq_ss_aug():
    Phi_a, Gam_a, C_a, H = augment(PHI, GAM, LIN.C)
    np.testing.assert_array_equal(Phi_a[:2, :2], PHI)
    np.testing.assert_array_equal(Phi_a[:2, 2:], GAM)
    np.testing.assert_array_equal(Phi_a[2:, :2], np.zeros((2, 2)))
    np.testing.assert_array_equal(Phi_a[2:, 2:], np.eye(2))
    np.testing.assert_array_equal(Gam_a, np.vstack([GAM, np.zeros((2, 2))]))
    np.testing.assert_array_equal(C_a, np.hstack([LIN.C, np.zeros((2, 2))]))
    np.testing.assert_array_equal(H, np.vstack([np.zeros((2, 2)), np.eye(2)]))


def test_steady_state_gain_solves_the_riccati_equation():
    Phi_a, _, C_a, H = augment(PHI, GAM, LIN.C)
    L = kalman_gain(Phi_a, C_a, H, Q_W, R_N)
    Qn = H @ Q_W @ H.T
    P = solve_discrete_are(Phi_a.T, C_a.T, Qn, R_N)
    S = C_a @ P @ C_a.T + R_N
    residual = Phi_a @ P @ Phi_a.T - Phi_a @ P @ C_a.T @ np.linalg.solve(S, C_a @ P @ Phi_a.T) \
        + Qn - P
    assert np.max(np.abs(residual)) < 1e-8 * max(1.0, np.max(np.abs(P)))
    np.testing.assert_allclose(L, P @ C_a.T @ np.linalg.inv(S), rtol=1e-9, atol=1e-12)
    # and the observer uses that very gain
    obs = KalmanObserver(PHI, GAM, LIN.C, Q_W, R_N, LIN.x0, LIN.u0)
    np.testing.assert_allclose(obs.L, P @ C_a.T @ np.linalg.inv(S), rtol=1e-9, atol=1e-12)


def test_steady_state_gain_is_the_limit_of_the_riccati_recursion():
    Phi_a, _, C_a, H = augment(PHI, GAM, LIN.C)
    L = kalman_gain(Phi_a, C_a, H, Q_W, R_N)
    P = np.eye(4)
    for _ in range(5000):
        K = P @ C_a.T @ np.linalg.inv(C_a @ P @ C_a.T + R_N)
        P = Phi_a @ (P - K @ C_a @ P) @ Phi_a.T + H @ Q_W @ H.T
    K = P @ C_a.T @ np.linalg.inv(C_a @ P @ C_a.T + R_N)
    np.testing.assert_allclose(L, K, rtol=1e-6, atol=1e-9)


def test_estimation_error_dynamics_are_stable():
    obs = KalmanObserver(PHI, GAM, LIN.C, Q_W, R_N, LIN.x0, LIN.u0)
    err = (np.eye(4) - obs.L @ obs.C_a) @ obs.Phi_a
    assert np.max(np.abs(np.linalg.eigvals(err))) < 1.0


def test_first_update_starts_from_the_measurement():
    obs = KalmanObserver(PHI, GAM, LIN.C, Q_W, R_N, LIN.x0, LIN.u0)
    obs.update(np.array([11.0, 1.42]), LIN.u0)
    np.testing.assert_allclose(obs.x, [11.0, 1.42])
    np.testing.assert_array_equal(obs.v, [0.0, 0.0])


@pytest.mark.parametrize("v_true", [[20.0, -10.0], [-35.0, 15.0]])
def test_observer_tracks_an_unmeasured_input_disturbance_step(v_true):
    """Plant: the discretised linear surge tank with an input disturbance stepping in at k = 50;
    the observer never sees it, and must estimate it with zero steady-state error."""
    v_true = np.array(v_true)
    obs = KalmanObserver(PHI, GAM, LIN.C, Q_W, R_N, LIN.x0, LIN.u0)
    rng = np.random.default_rng(1)
    dx = np.zeros(2)
    u_prev = LIN.u0
    for k in range(600):
        u = LIN.u0 + (rng.normal(size=2) * 5.0 if k < 300 else 0.0)  # excitation, then held
        obs.update(LIN.C @ (dx + LIN.x0), u_prev)
        if k == 49:
            np.testing.assert_allclose(obs.v, [0.0, 0.0], atol=1e-6)
        v = v_true if k >= 50 else np.zeros(2)
        dx = PHI @ dx + GAM @ (u - LIN.u0 + v)
        u_prev = u
    obs.update(LIN.C @ (dx + LIN.x0), u_prev)
    np.testing.assert_allclose(obs.v, v_true, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(obs.x, dx + LIN.x0, rtol=1e-9, atol=1e-8)


def test_observer_without_disturbance_leaves_v_at_zero():
    obs = KalmanObserver(PHI, GAM, LIN.C, Q_W, R_N, LIN.x0, LIN.u0)
    dx = np.array([0.5, -0.01])
    u = LIN.u0 + np.array([10.0, -5.0])
    for _ in range(200):
        obs.update(LIN.C @ (dx + LIN.x0), u)
        dx = PHI @ dx + GAM @ (u - LIN.u0)
    np.testing.assert_allclose(obs.v, [0.0, 0.0], atol=1e-8)
