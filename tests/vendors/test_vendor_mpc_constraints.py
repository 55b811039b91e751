"""Constraint handling of the reference vendors (seed 4.2, eq. MPC problem; seed 3.4 and 4.5).

MV bounds and rate limits are hard, output bounds soft (one slack per output, weight Psi).
Also: the ``constraints`` verb is honoured from the very next move, and the linear and nonlinear
MPC agree near the operating point (seed Figs. 8-10: "practically identical").
"""

from __future__ import annotations

import numpy as np
import pytest
from cloudapc_vendor_lmpc import LinearMPC
from cloudapc_vendor_nmpc import NonlinearMPC
from pydantic import ValidationError

from cloudapc.protocol import ConstraintsUpdate, Observation

V_MAX = 20.0
#: The QP solver's tolerance is 1e-6 in scaled units; the soft bound was met to within 4e-5 m3
#: (measured with OSQP; DAQP's solutions are exact).
V_TOL = 1e-3


# -- an unreachable density: the feed is lighter than the set-point ------------------------------
def test_unreachable_density_shuts_the_water_off(vendor_cls, make, closed_loop, within_limits):
    trace = closed_loop(make(vendor_cls), n=150, r=(10.0, 1.45), d=lambda t: [1.35])
    within_limits(trace)
    q_w = trace.u[:, 1]
    # 1e-3 m3/h: a solver's 1e-6 in moves scaled by the 100 m3/h rate limit (1.3e-4 with OSQP)
    assert np.all(q_w[50:] <= 1e-3), f"water not shut off: max q_w {q_w[50:].max()}"
    # the density goes as high as it can, that of the feed
    assert abs(trace.y[-1, 1] - 1.35) < 1e-3
    # and the level is held: the feed replaces the water (q_i -> q_o = 750 m3/h)
    assert abs(trace.u[-1, 0] - 750.0) < 1.0
    assert abs(trace.y[-1, 0] - 10.0) < 0.1


def test_unreachable_density_for_long_stays_finite(mpc_cls, make, closed_loop, within_limits):
    """Twice as long at the bound: no wind-up, no NaN, q_w pinned at its lower bound."""
    trace = closed_loop(make(mpc_cls), n=300, r=(10.0, 1.45), d=lambda t: [1.35])
    within_limits(trace)
    assert np.all(trace.u[100:, 1] <= 1e-3)
    assert np.ptp(trace.u[-50:], axis=0).max() < 1.0   # at rest, not oscillating


# -- soft output bounds: the level limit v <= 20 m3 ---------------------------------------------
def _recording_predictions(controller):
    """Wrap the real loop's QP so that every solve records its predicted outputs
    ``Y = y_free + G dU`` (N_p rows of (v, rho))."""
    mpc = controller.loops["real"].mpc
    solve = mpc.solve
    predictions: list[np.ndarray] = []

    def recording(y_free, r, u_prev):
        sol = solve(y_free, r, u_prev)
        predictions.append((y_free + mpc._G @ sol.dU).reshape(-1, 2))
        return sol

    mpc.solve = recording
    return predictions


def test_level_near_its_limit_stays_below_it(mpc_cls, make, closed_loop, within_limits):
    controller = make(mpc_cls)
    predictions = _recording_predictions(controller)
    trace = closed_loop(controller, n=150, r=(19.9, 1.4), d=lambda t: [1.5])
    within_limits(trace)
    assert trace.y[:, 0].max() <= V_MAX + V_TOL, trace.y[:, 0].max()
    P = np.array(predictions)
    assert P.shape == (150, 30, 2)
    assert P[:, :, 0].max() <= V_MAX + V_TOL, P[:, :, 0].max()
    # the constraint is active in the predictions (so the check is not vacuous) ...
    assert P[:, :, 0].max() > V_MAX - 0.01
    # ... and the set-point is still reached
    assert abs(trace.y[-1, 0] - 19.9) < 0.05
    assert abs(trace.y[-1, 1] - 1.4) < 1e-3


def test_level_set_point_beyond_the_limit_is_not_followed(mpc_cls, make, closed_loop,
                                                          within_limits):
    """A set-point of 21 m3 (which no scenario may give, but a vendor must survive): the heavy
    slack weight Psi holds the level at its 20 m3 bound while the density stays on target."""
    trace = closed_loop(make(mpc_cls), n=150, r=(21.0, 1.4), d=lambda t: [1.5])
    within_limits(trace)
    assert trace.y[:, 0].max() <= V_MAX + 0.01, trace.y[:, 0].max()
    assert abs(trace.y[-1, 0] - V_MAX) < 0.05
    assert abs(trace.y[-1, 1] - 1.4) < 1e-3


# -- the constraints verb ------------------------------------------------------------------------
NEW = ConstraintsUpdate(u_min=(400.0, 0.0), u_max=(1000.0, 200.0), du_max=(20.0, 20.0))


def test_constraints_update_is_honoured_at_the_next_move(vendor_cls, make, closed_loop,
                                                        within_limits):
    # the update comes right before the first move of the free loop larger than 20 m3/h
    # (a sample or two after the feed step at sample 10)
    free = closed_loop(make(vendor_cls), n=40)
    large = np.flatnonzero(np.abs(free.du).max(axis=1) > 20.0)
    assert large.size, "precondition: the free loop never moves more than 20 m3/h"
    UPDATE_AT = int(large[0])

    def update(k, controller):
        if k == UPDATE_AT:
            controller.constraints(NEW)

    trace = closed_loop(make(vendor_cls), n=150, before=update)
    within_limits(trace)
    after = trace.u[UPDATE_AT:]                     # the input before the update, then moves
    moves = np.abs(np.diff(after, axis=0))
    assert moves[0].max() <= 20.0 + 1e-6, f"first move after the update: {moves[0]}"
    assert moves.max() <= 20.0 + 1e-6
    assert np.all(after[1:] >= np.array(NEW.u_min) - 1e-6)
    assert np.all(after[1:] <= np.array(NEW.u_max) + 1e-6)
    # the water is needed above its new bound (250 / 1.1 = 227): it sits on it
    assert abs(trace.u[-1, 1] - 200.0) < 1e-3


def test_tightened_bound_below_the_input_is_approached_at_the_rate_limit(vendor_cls, make):
    """Where u_prev lies outside the new bounds the rate limit wins: the move heads for the
    bound at 20 m3/h per sample, it does not jump."""
    c = make(vendor_cls)
    obs = Observation(k=0, t=0.0, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0))
    c.step(obs)
    c.constraints(ConstraintsUpdate(u_min=(300.0, 0.0), u_max=(500.0, 750.0),
                                    du_max=(20.0, 20.0)))
    u = np.array(c.step(Observation(k=1, t=0.002, y=(10.0, 1.4), r=(10.0, 1.4),
                                    u_prev=(600.0, 150.0))), float)
    assert u[0] == pytest.approx(580.0, abs=1e-6)
    assert abs(u[1] - 150.0) <= 20.0 + 1e-6


def test_constraints_update_reaches_the_shadow_loop_too(vendor_cls, make):
    c = make(vendor_cls)
    c.constraints(ConstraintsUpdate(u_min=(300.0, 0.0), u_max=(1200.0, 750.0),
                                    du_max=(5.0, 5.0)))
    u_prev = (600.0, 150.0)
    c.shadow_step(Observation(k=0, t=0.0, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=u_prev))
    u = np.array(c.shadow_step(Observation(k=1, t=0.002, y=(12.0, 1.3), r=(10.0, 1.4),
                                           u_prev=u_prev)), float)
    assert np.abs(u - u_prev).max() <= 5.0 + 1e-6
    assert np.abs(u - u_prev).max() > 4.0          # it wanted to move: the limit was active


# -- linear and nonlinear MPC near the operating point ----------------------------------------
@pytest.mark.parametrize("y", [(10.1, 1.402), (9.9, 1.398), (10.0, 1.405)])
def test_lmpc_and_nmpc_first_moves_agree_near_the_operating_point(spec, y):
    moves = []
    for cls in (LinearMPC, NonlinearMPC):
        c = cls()
        c.init(spec)
        c.step(Observation(k=0, t=0.0, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0)))
        moves.append(np.array(c.step(Observation(k=1, t=0.002, y=y, r=(10.0, 1.4),
                                                 u_prev=(600.0, 150.0))), float))
    lin, nonlin = moves
    assert np.abs(lin - np.array([600.0, 150.0])).max() > 1.0   # both really move
    assert np.abs(lin - nonlin).max() < 3.0, (lin, nonlin)


def test_lmpc_and_nmpc_closed_loops_agree(spec, closed_loop):
    traces = []
    for cls in (LinearMPC, NonlinearMPC):
        c = cls()
        c.init(spec)
        traces.append(closed_loop(c, n=150))
    lin, nonlin = traces
    assert np.abs(lin.u - nonlin.u).max() < 3.0
    assert np.abs(lin.y[:, 1] - nonlin.y[:, 1]).max() < 5e-4


# -- tightened rate limits: bugs of the condensed QP --------------------------------------------
def test_mpc_settles_under_a_tightened_rate_limit(mpc_cls, make, closed_loop, within_limits):
    tight = ConstraintsUpdate(u_min=(300.0, 0.0), u_max=(1200.0, 750.0), du_max=(10.0, 10.0))

    def update(k, controller):
        if k == 0:
            controller.constraints(tight)

    trace = closed_loop(make(mpc_cls), n=300, before=update)     # feed step at 0.02 h
    within_limits(trace, du_max=(10.0, 10.0))
    late = trace.t >= 0.3 - 1e-9
    e = np.abs(trace.y[late] - np.array([10.0, 1.4]))
    assert e[:, 1].max() < 1e-3 and e[:, 0].max() < 0.05, e.max(axis=0)


def test_a_zero_rate_limit_is_refused_with_what_to_do_instead():
    with pytest.raises(ValidationError, match="set u_min = u_max"):
        ConstraintsUpdate(u_min=(300.0, 0.0), u_max=(1200.0, 750.0), du_max=(0.0, 20.0))


def test_mpc_with_one_input_frozen_by_its_bounds_still_moves_the_other(mpc_cls, make,
                                                                         closed_loop):
    frozen = ConstraintsUpdate(u_min=(600.0, 0.0), u_max=(600.0, 750.0), du_max=(100.0, 20.0))

    def update(k, controller):
        if k == 12:
            controller.constraints(frozen)

    trace = closed_loop(make(mpc_cls), n=60, before=update)
    after = trace.u[14:]
    assert np.all(np.abs(after[:, 0] - 600.0) < 1e-9)    # q_i frozen, as asked
    assert np.ptp(after[:, 1]) > 5.0, "q_w never moved although 20 m3/h per sample is allowed"
    assert np.all(np.abs(np.diff(trace.u[12:, 1])) <= 20.0 + 1e-9)
