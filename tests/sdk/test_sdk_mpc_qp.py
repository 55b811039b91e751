"""The parts of the condensed MPC's QP (cloudapc.sdk.mpc_qp), each alone."""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.model import SURGE_TANK
from cloudapc.sdk.mpc import MPCSettings
from cloudapc.sdk.mpc_qp import CondensedCost, ConstraintRows, Scaling, SolverStats
from cloudapc.sdk.qp import QPResult

S = MPCSettings(N_p=6, N_c=2, N_b=3, Q=(1e-3, 1.0), R=(0.5e-7, 0.5e-7), Psi=(1e7, 1e7))
P = SURGE_TANK
Y_MIN = np.array([o.lo for o in P.outputs])
Y_MAX = np.array([o.hi for o in P.outputs])
SC = Scaling.of(S, P.u_min, P.u_max, P.du_max, Y_MIN, Y_MAX)


def test_a_scaled_solution_unscales_to_the_rate_limit_and_a_thousandth_of_the_range():
    z = np.ones(2 * S.N_c + 2)
    dU, delta = SC.unscale(z)
    np.testing.assert_array_equal(dU, np.tile(P.du_max, S.N_c))
    np.testing.assert_allclose(delta, 1e-3 * (Y_MAX - Y_MIN))


def test_holding_the_input_meets_every_row_from_inside_the_limits():
    rows = ConstraintRows(S, 2, 2, SC)
    u_prev = (P.u_min + P.u_max) / 2
    y_free = np.tile((Y_MIN + Y_MAX) / 2, S.N_p)
    lower, upper = rows.bounds(y_free, u_prev, *SC.move_box(u_prev), SC)
    Az = rows.A @ np.zeros(rows.A.shape[1])
    assert np.all(lower <= Az) and np.all(Az <= upper)
    outside = np.tile(Y_MAX + 1.0, S.N_p)  # an output above its range: only the slack helps
    lower, upper = rows.bounds(outside, u_prev, *SC.move_box(u_prev), SC)
    assert not np.all(rows.A @ np.zeros(rows.A.shape[1]) <= upper)


def test_the_cost_puts_the_moves_largest_curvature_at_one():
    cost = CondensedCost(S, 2, 2)
    G = np.random.default_rng(0).normal(size=(2 * S.N_p, 2 * S.N_c)) * 1e3
    cost.write(SC.per_scaled_move(G), SC)
    assert np.max(np.diag(cost.P)[: 2 * S.N_c]) == pytest.approx(1.0, rel=1e-12)
    q = cost.linear(np.zeros(2 * S.N_p))
    np.testing.assert_array_equal(q, 0.0)


def test_solver_stats_count_every_status_and_time():
    stats = SolverStats()
    for status, t in (("solved", 1e-4), ("solved", 2e-4), ("primal infeasible", 3e-4)):
        stats.record(QPResult(None, status, 1, t))
    assert stats.statuses == {"solved": 2, "primal infeasible": 1}
    assert stats.solve_times_s == [1e-4, 2e-4, 3e-4]
