"""The local fallback PI (seed eq. controller_3) on the mismatched nonlinear surge tank."""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.model import SURGE_TANK, rk4_step
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import Observation
from cloudapc.site import LOCAL_PI_NAME, LocalPI, Sensed, SimulatedGateway

DT = 0.002
R = (10.0, 1.4)


@pytest.fixture(scope="module")
def spec():
    return plant_spec(SURGE_TANK, [1e-3, 1.0])


def make_pi(spec) -> LocalPI:
    pi = LocalPI()
    pi.init(spec)
    return pi


def obs(k, x, u_prev) -> Observation:
    return Observation(k=k, t=k * DT, y=tuple(x), r=R, u_prev=tuple(u_prev))


def run(pi, plant, x, u_prev, rho_i, k0, n):
    """Closed loop for n samples; returns the final state, input and the trajectory."""
    xs, us = [], []
    for k in range(k0, k0 + n):
        u = pi.step(obs(k, x, u_prev))
        us.append((u_prev, u))
        x = rk4_step(plant, x, u, [rho_i], DT)
        xs.append(x)
        u_prev = list(u)
    return x, u_prev, np.array(xs), us


def test_design_is_eq_controller_3(spec):
    A, B, C, D = LocalPI().design(spec)
    np.testing.assert_allclose(C, np.diag([84.0 * 50, -1505.7 * 75]))
    np.testing.assert_allclose(D, np.diag([84.0, -1505.7]))
    assert LocalPI.info.name == LOCAL_PI_NAME


def test_unknown_plant_has_no_tuning(spec):
    with pytest.raises(ValueError, match="no PI tuning"):
        LocalPI().design(spec.model_copy(update={"plant": "boiler"}))


def test_rejects_a_feed_density_step_on_the_mismatched_plant(spec):
    plant = SURGE_TANK.with_input_gains([1, 1.1])
    pi = make_pi(spec)
    # settle the mismatch first (at nominal inputs the real tank fills at 15 m3/h)
    x, u_prev, _, moves0 = run(pi, plant, [10.0, 1.4], [600.0, 150.0], 1.5, 0, 150)
    assert abs(x[0] - 10.0) < 1e-3 and abs(x[1] - 1.4) < 1e-3
    # the seed's +0.1 t/m3 step in rho_i
    x, u_prev, xs, moves1 = run(pi, plant, x, u_prev, 1.6, 150, 150)   # 0.3 h
    assert np.max(np.abs(xs[:, 1] - 1.4)) > 0.005                      # it was disturbed
    assert abs(x[0] - 10.0) < 1e-3 and abs(x[1] - 1.4) < 1e-3           # and recovered
    for before, after in moves0 + moves1:
        assert np.all(np.abs(np.subtract(after, before)) <= 100.0 + 1e-9)
    # the new steady state: less feed, more water (rho_i q_i + 1.1 q_w = 1.4 * 750 etc.)
    q_i, q_w = u_prev
    assert q_i + 1.1 * q_w == pytest.approx(750.0, abs=0.5)
    assert 1.6 * q_i + 1.1 * q_w == pytest.approx(1.4 * 750.0, abs=0.5)


def test_handover_from_an_arbitrary_input_is_bumpless(spec):
    plant = SURGE_TANK.with_input_gains([1, 1.1])
    pi = make_pi(spec)
    run(pi, plant, [10.0, 1.4], [600.0, 150.0], 1.6, 0, 100)   # its own history
    u_prev = (700.0, 100.0)
    o = obs(100, R, u_prev)                                   # at the set-point: zero error
    pi.handover(o)
    u = pi.step(o)
    assert np.all(np.abs(np.subtract(u, u_prev)) <= 100.0)
    assert np.all(np.abs(np.subtract(u, u_prev)) < 5.0)
    np.testing.assert_allclose(u, u_prev, atol=1e-6)


def test_handover_with_an_error_continues_from_u_prev(spec):
    pi = make_pi(spec)
    pi.step(obs(0, R, (600.0, 150.0)))
    u_prev = (650.0, 200.0)
    o = obs(1, (10.3, 1.39), u_prev)
    pi.handover(o)
    u = pi.step(o)
    np.testing.assert_allclose(u, u_prev, atol=1e-6)
    # and then it integrates the error, a little at a time
    u2 = pi.step(obs(2, (10.3, 1.39), u))
    assert 0 < np.max(np.abs(np.subtract(u2, u))) < 100.0


def test_without_handover_the_real_loop_keeps_its_state(spec):
    pi = make_pi(spec)
    pi.step(obs(0, R, (600.0, 150.0)))
    u = pi.step(obs(1, R, (700.0, 100.0)))    # no handover: no back-initialisation
    np.testing.assert_allclose(u, (600.0, 150.0), atol=1e-6)


def test_shadow_and_real_loops_are_independent(spec):
    pi = make_pi(spec)
    pi.shadow_step(obs(0, (10.0, 1.4), (600.0, 150.0)))
    u = pi.step(obs(0, R, (700.0, 100.0)))
    np.testing.assert_allclose(u, (700.0, 100.0), atol=1e-6)
    s = pi.shadow_step(obs(1, (10.0, 1.4), (600.0, 150.0)))
    np.testing.assert_allclose(s, (600.0, 150.0), atol=1e-6)


def test_the_decoupled_pi_has_no_feed_cap(spec):
    """Its feed answers the level alone, so the level loop itself keeps inflow equal to
    outflow; the seed's cap would only freeze it (docs/controllers.md). Back-initialised at
    (760, 0) with no error it holds 760 m3/h."""
    pi = make_pi(spec)
    u_prev = (760.0, 0.0)
    pi.handover(obs(0, R, u_prev))
    u = pi.step(obs(0, R, u_prev))
    assert u[0] == pytest.approx(760.0) and u[1] == 0.0


def test_feed_cap_released_while_the_level_is_low(spec):
    """Below its set-point the level must be able to recover, even with the water shut: with a
    gain error on the feed the nominal outflow no longer balances the tank."""
    pi = make_pi(spec)
    u_prev = (740.0, 0.0)
    pi.handover(obs(0, R, u_prev))
    pi.step(obs(0, R, u_prev))
    u = pi.step(obs(1, (9.5, 1.4), u_prev))   # volume low: wants more feed (+42 m3/h)
    assert u[0] == pytest.approx(740.0 + 84.0 * 0.5, abs=1.0) and u[1] == 0.0


def test_local_pi_keeps_the_tank_with_a_feed_gain_error(spec):
    """q_i gain 0.95 and the feed density below the set-point: the water shuts, and a cap held
    at the nominal outflow would drain the tank (it did: v fell below 3 m3 by 0.48 h). Now the
    level dips to 8.8 m3 while the water shuts, and returns."""
    plant = SURGE_TANK.with_input_gains([0.95, 1.0])
    pi = make_pi(spec)
    x, u = [10.0, 1.4], [600.0, 150.0]
    vs = []
    for k in range(500):
        o = obs(k, tuple(x), u)
        if k == 0:
            pi.handover(o)
        u = list(pi.step(o))
        x = rk4_step(plant, x, u, [1.35 if k >= 50 else 1.5], 0.002)
        vs.append(x[0])
    assert min(vs) > 8.5 and abs(vs[-1] - 10.0) < 0.05


def test_handover_next_to_the_cap_respects_the_rate_limit(spec):
    pi = make_pi(spec)
    u_prev = (900.0, 0.0)
    o = obs(0, R, u_prev)
    pi.handover(o)
    u = pi.step(o)
    assert np.all(np.abs(np.subtract(u, u_prev)) <= 100.0 + 1e-9), u


def test_constraints_update_reaches_the_laws(spec):
    from cloudapc.protocol import ConstraintsUpdate

    pi = make_pi(spec)
    pi.step(obs(0, R, (600.0, 150.0)))
    pi.constraints(ConstraintsUpdate(u_min=(300.0, 0.0), u_max=(1200.0, 750.0),
                                     du_max=(5.0, 5.0)))
    u = pi.step(obs(1, (5.0, 1.3), (600.0, 150.0)))
    assert np.all(np.abs(np.subtract(u, (600.0, 150.0))) <= 5.0 + 1e-9)


def test_simulated_plant_advances_with_rk4():
    plant = SURGE_TANK.with_input_gains([1, 1.1])
    site = SimulatedGateway(plant, np.array([[1.6], [1.5]]))
    assert site.sense(0) == Sensed([10.0, 1.4], [1.6])
    assert site.act(0, [600.0, 150.0]) == [600.0, 150.0]
    want = rk4_step(plant, [10.0, 1.4], [600.0, 150.0], [1.6], plant.dt)
    np.testing.assert_allclose(site.sense(1).y, want, rtol=1e-15)
    assert site.truth().x == site.sense(1).y  # every state measured
    assert SimulatedGateway(plant, np.array([[1.6]]), measured=False).sense(0).d is None
