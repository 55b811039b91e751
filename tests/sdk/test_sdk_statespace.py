"""StateSpaceController: PI matrices, back-initialisation (eq. cntrl_ss_init), anti-windup."""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.model import SURGE_TANK
from cloudapc.model.spec import plant_spec
from cloudapc.sdk import StateSpaceController, cap_while_at_lower, pi_matrix

DT = 0.002
U_MIN = np.array([300.0, 0.0])
U_MAX = np.array([1200.0, 750.0])
DU = np.array([100.0, 100.0])
K_LOCAL = np.array([[84.0, 0.0], [0.0, -1505.7]])
A_LOCAL = np.array([[50.0, 0.0], [0.0, 75.0]])


def local_pi(**kw) -> StateSpaceController:
    A, B, C, D = pi_matrix(K_LOCAL, A_LOCAL)
    return StateSpaceController(A, B, C, D, DT, U_MIN, U_MAX, DU, **kw)


def inverse_law() -> StateSpaceController:
    from cloudapc_vendor_inverse import ModifiedInverse

    A, B, C, D = ModifiedInverse().design(plant_spec(SURGE_TANK, [1e-3, 1.0]))
    return StateSpaceController(A, B, C, D, DT, U_MIN, U_MAX, DU)


def test_pi_matrix_of_the_local_pi_is_eq_controller_3():
    A, B, C, D = pi_matrix(K_LOCAL, A_LOCAL)
    np.testing.assert_array_equal(A, np.zeros((2, 2)))
    np.testing.assert_array_equal(B, np.eye(2))
    np.testing.assert_allclose(C, np.diag([84.0 * 50.0, -1505.7 * 75.0]), rtol=1e-15)
    np.testing.assert_array_equal(D, np.diag([84.0, -1505.7]))


def test_pi_matrix_rejects_mismatched_shapes():
    with pytest.raises(ValueError):
        pi_matrix(np.eye(2), np.ones((2, 3)))
    with pytest.raises(ValueError):
        pi_matrix(np.ones(2), np.ones(2))


def test_pi_matrix_is_the_transfer_function_at_a_frequency():
    K = np.array([[0.8, 20.0], [0.2, -20.0]])
    a = np.array([[41.3, 75.0], [165.0, 75.0]])
    A, B, C, D = pi_matrix(K, a)
    s = 3.0j
    G = C @ np.linalg.inv(s * np.eye(2) - A) @ B + D
    np.testing.assert_allclose(G, K * (s + a) / s, rtol=1e-12)


def test_discretised_pi_integrates_the_error():
    law = local_pi()
    np.testing.assert_allclose(law.Phi, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(law.Gamma, DT * np.eye(2), rtol=1e-12)


@pytest.mark.parametrize("make", [local_pi, inverse_law], ids=["local-pi", "inverse"])
@pytest.mark.parametrize("seed", range(5))
def test_back_initialise_gives_u_prev_without_a_bump(make, seed):
    rng = np.random.default_rng(seed)
    law = make()
    law.x = rng.normal(size=2) * 1e3   # whatever state it had from its shadow loop
    u_prev = np.array([rng.uniform(400, 1100), rng.uniform(100, 650)])
    e = np.array([rng.normal() * 0.5, rng.normal() * 0.02])
    law.back_initialise(u_prev, e)
    np.testing.assert_allclose(law.C @ law.x + law.D @ e, u_prev, rtol=1e-12)
    u, clipped = law.step(e, u_prev)
    assert not clipped
    np.testing.assert_allclose(u, u_prev, rtol=1e-12, atol=1e-9)


def test_back_initialise_uses_u_minus_D_e():
    law = local_pi()
    u_prev = np.array([600.0, 150.0])
    e = np.array([0.1, 0.01])
    law.back_initialise(u_prev, e)
    want = np.linalg.solve(law.C, u_prev - law.D @ e)
    np.testing.assert_allclose(law.x, want, rtol=1e-12)


def test_integration_runs_while_unclamped():
    law = local_pi()
    law.back_initialise(np.array([600.0, 150.0]), np.zeros(2))
    x0 = law.x.copy()
    e = np.array([0.01, 0.0001])
    u, clipped = law.step(e, np.array([600.0, 150.0]))
    assert not clipped
    np.testing.assert_allclose(law.x, x0 + DT * e, rtol=1e-12)


def test_integration_frozen_at_the_rate_limit():
    law = local_pi()
    u_prev = np.array([600.0, 150.0])
    law.back_initialise(u_prev, np.zeros(2))
    x0 = law.x.copy()
    e = np.array([5.0, 0.0])                 # 84 * 5 = 420 m3/h asked in one sample
    u, clipped = law.step(e, u_prev)
    assert clipped
    np.testing.assert_allclose(u, [700.0, 150.0])
    np.testing.assert_array_equal(law.x, x0)


def test_integration_frozen_at_a_bound():
    law = local_pi()
    u_prev = np.array([1180.0, 150.0])
    law.back_initialise(u_prev, np.zeros(2))
    x0 = law.x.copy()
    e = np.array([0.5, 0.0])                 # +42 m3/h: inside the rate limit, past 1200
    u, clipped = law.step(e, u_prev)
    assert clipped
    np.testing.assert_allclose(u, [1200.0, 150.0])
    np.testing.assert_array_equal(law.x, x0)


def test_integration_frozen_by_the_extra_limit():
    law = local_pi(extra_limit=lambda u, e: cap_while_at_lower(u, U_MIN, 0, 1, 750.0))
    u_prev = np.array([740.0, 0.0])
    law.back_initialise(u_prev, np.zeros(2))
    x0 = law.x.copy()
    e = np.array([0.5, 0.0])                 # q_i 740 -> 782, q_w stays at 0: capped at 750
    u, clipped = law.step(e, u_prev)
    assert clipped
    np.testing.assert_allclose(u, [750.0, 0.0])
    np.testing.assert_array_equal(law.x, x0)


def test_extra_limit_never_breaks_the_rate_limit():
    law = local_pi(extra_limit=lambda u, e: cap_while_at_lower(u, U_MIN, 0, 1, 750.0))
    u_prev = np.array([900.0, 0.0])          # left there by another controller
    law.back_initialise(u_prev, np.zeros(2))
    u, _ = law.step(np.zeros(2), u_prev)
    assert np.all(np.abs(u - u_prev) <= DU + 1e-9), u


def test_set_limits_takes_effect():
    law = local_pi()
    u_prev = np.array([600.0, 150.0])
    law.back_initialise(u_prev, np.zeros(2))
    law.set_limits(U_MIN, U_MAX, np.array([10.0, 10.0]))
    u, clipped = law.step(np.array([5.0, 0.0]), u_prev)
    assert clipped
    np.testing.assert_allclose(u, [610.0, 150.0])


def test_bad_limit_shapes_raise():
    A, B, C, D = pi_matrix(K_LOCAL, A_LOCAL)
    with pytest.raises(ValueError):
        StateSpaceController(A, B, C, D, DT, U_MIN[:1], U_MAX, DU)
    with pytest.raises(ValueError):
        StateSpaceController(A, B, C, np.eye(3), DT, U_MIN, U_MAX, DU)
