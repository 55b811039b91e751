"""Bumpless transfer (seed 3.3): a vendor that takes the plant over continues from u(k-1).

Scenario, for each vendor:

1. samples 0..39: the vendor drives the real (mismatched) plant itself, so its real-loop state
   is not fresh when it is handed the plant again;
2. samples 40..164: the site's local PI drives the real plant while the feed density steps to
   1.6 t/m3; the vendor gets ``observe`` with every real sample;
3. throughout: the vendor's shadow loop runs on a separate simulation of the nominal model with
   the nominal feed density, so its shadow input stays near (600, 150) while the real input
   settles near (500, 227): 100 and 77 m3/h apart;
4. sample 165: ``handover`` and then ``step``.

Tolerance of the first move: measured 0.013 m3/h (MPCs with Q_w = 30 I, through the real
observer that followed ``observe``; 1e-5 m3/h with Q_w = 100 I) and 1e-13 m3/h (the inverse
controller, back-initialised). A controller whose real observer did not follow ``observe`` jumps
82 m3/h on this scenario; a feedback law not back-initialised at ``handover`` continues from its
old state and jumps 100 m3/h. 0.5 m3/h is 200 times below the rate limit and leaves a margin of
40 over the measured value for retuning of the observers.
"""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.model import SURGE_TANK, rk4_step
from cloudapc.protocol import Observation
from cloudapc.site import LocalPI

DT = SURGE_TANK.dt
R = (10.0, 1.4)
OWN, OTHER = 40, 125            # samples the vendor drives, then the local PI
FIRST_MOVE_TOL = 0.5            # m3/h, see the module docstring
RATE = 100.0
FOLLOWING = 10


def _feed(k: int) -> list[float]:
    return [1.6 if k >= 50 else 1.5]


def _handover_run(controller, spec, true_plant):
    """Run phases 1-3 and return (observation at handover, shadow input, the 11 real moves)."""
    pi = LocalPI()
    pi.init(spec)
    x, u = [10.0, 1.4], [600.0, 150.0]          # the real plant
    xs, us = [10.0, 1.4], [600.0, 150.0]        # the vendor's shadow loop, nominal model
    for k in range(OWN + OTHER):
        t = k * DT
        us = [float(v) for v in controller.shadow_step(
            Observation(k=k, t=t, y=tuple(xs), r=R, u_prev=tuple(us)))]
        xs = rk4_step(SURGE_TANK, xs, us, [1.5], DT)
        obs = Observation(k=k, t=t, y=tuple(x), r=R, u_prev=tuple(u))
        if k < OWN:
            u = [float(v) for v in controller.step(obs)]
        else:
            if k == OWN:
                pi.handover(obs)
            controller.observe(obs)
            u = [float(v) for v in pi.step(obs)]
        x = rk4_step(true_plant, x, u, _feed(k), DT)
    k = OWN + OTHER
    handover_obs = Observation(k=k, t=k * DT, y=tuple(x), r=R, u_prev=tuple(u))
    controller.handover(handover_obs)
    moves = [list(u)]
    for j in range(FOLLOWING + 1):
        kk = k + j
        obs = handover_obs if j == 0 else Observation(k=kk, t=kk * DT, y=tuple(x), r=R,
                                                      u_prev=tuple(u))
        us = [float(v) for v in controller.shadow_step(
            Observation(k=kk, t=kk * DT, y=tuple(xs), r=R, u_prev=tuple(us)))]
        xs = rk4_step(SURGE_TANK, xs, us, [1.5], DT)
        u = [float(v) for v in controller.step(obs)]
        moves.append(u)
        x = rk4_step(true_plant, x, u, _feed(kk), DT)
    return handover_obs, np.array(us), np.array(moves)


@pytest.fixture
def handed_over(vendor_cls, make, spec, true_plant):
    return _handover_run(make(vendor_cls), spec, true_plant)


def test_scenario_makes_shadow_and_real_inputs_differ(handed_over):
    """Precondition: a controller continuing from its shadow loop would jump."""
    obs, u_shadow, _ = handed_over
    assert np.abs(u_shadow - np.array(obs.u_prev)).max() > 50.0


def test_first_real_move_continues_from_the_applied_input(handed_over):
    obs, _, moves = handed_over
    first = np.abs(moves[1] - np.array(obs.u_prev))
    assert first.max() < FIRST_MOVE_TOL, f"first move after handover jumps {first} m3/h"


def test_following_moves_stay_clear_of_the_rate_limit(handed_over):
    _, _, moves = handed_over
    du = np.abs(np.diff(moves, axis=0))
    assert du.shape == (FOLLOWING + 1, 2)
    # "without hitting it": a move pinned at the rate limit would mean a bump was clamped away
    assert du.max() < 0.5 * RATE, du.max(axis=0)


def test_handover_is_bumpless_mid_transient_too(vendor_cls, make, true_plant, spec):
    """A handover while the local PI is still rejecting the disturbance (20 samples after the
    step): the vendor may correct (it is tuned faster than the PI), but from u(k-1), well below
    the rate limit."""
    controller = make(vendor_cls)
    pi = LocalPI()
    pi.init(spec)
    x, u = [10.0, 1.4], [600.0, 150.0]
    xs, us = [10.0, 1.4], [600.0, 150.0]
    K = 70                                        # 20 samples after the step at 50
    for k in range(K):
        t = k * DT
        us = [float(v) for v in controller.shadow_step(
            Observation(k=k, t=t, y=tuple(xs), r=R, u_prev=tuple(us)))]
        xs = rk4_step(SURGE_TANK, xs, us, [1.5], DT)
        obs = Observation(k=k, t=t, y=tuple(x), r=R, u_prev=tuple(u))
        controller.observe(obs)
        u = [float(v) for v in pi.step(obs)]
        x = rk4_step(true_plant, x, u, _feed(k), DT)
    obs = Observation(k=K, t=K * DT, y=tuple(x), r=R, u_prev=tuple(u))
    controller.handover(obs)
    first = np.abs(np.array(controller.step(obs), float) - np.array(u))
    # measured: 0 (inverse, back-initialised), 12-16 m3/h (MPCs: their own faster correction,
    # the size of their moves in a loop of their own); without `observe` they jump 72-75 m3/h
    assert first.max() < 0.4 * RATE, first
