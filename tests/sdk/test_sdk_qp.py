"""The condensed MPC QP by DAQP (the default) and by OSQP, and CasADi functions called by buffer.

Both solvers are fed the very same QPs, taken along a closed loop of the linear surge tank with
set-point steps that drive the soft output bound and the rate limits active. DAQP's solution is
an exact active-set one: its cost is never above OSQP's by more than OSQP's own tolerance lets
OSQP's solution stray outside the constraints (measured: 1.4e-8 relative). OSQP stops on its
residuals (1e-6, scaled), which on these stiff QPs (the slack weighs 1e7) leaves its moves up to
0.016 m3/h from DAQP's (measured; 0.05 m3/h asked, half a thousandth of the rate limit).
"""

from __future__ import annotations

import copy
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from cloudapc.sdk import Compiled, CondensedMPC
from tests.sdk.test_sdk_mpc import GAM, LIN, PHI, Y_MAX, Y_MIN, G, P, S, y_free


def cost(yf: np.ndarray, r: np.ndarray, dU: np.ndarray, delta: np.ndarray) -> float:
    """The seed's objective in the spec's units, for one solution."""
    e = (np.tile(r, S.N_p) - (yf + G @ dU)).reshape(S.N_p, 2)
    return float(np.sum(e ** 2 * np.array(S.Q)) + np.sum(dU ** 2 * np.tile(S.R, S.N_c))
                 + np.sum(delta ** 2 * np.array(S.Psi)))


def test_daqp_and_osqp_solve_the_same_qps_daqp_exactly():
    y_max = Y_MAX.copy()
    y_max[0] = 12.0  # a soft bound on v that the set-point steps run into
    mpcs = {name: CondensedMPC(replace(S, solver=name), P.u_min, P.u_max, P.du_max, Y_MIN,
                               y_max, G) for name in ("daqp", "osqp")}
    x, u = LIN.x0.copy(), LIN.u0.copy()
    r = LIN.C @ LIN.x0
    worst_move, active_rate = 0.0, 0
    for k in range(300):
        if k == 20:
            r = r + np.array([4.0, 0.05])  # v to 14 m3, above its soft bound: the slack works
        if k == 150:
            r = LIN.C @ LIN.x0 - np.array([2.0, 0.08])
        yf = y_free(x, u)
        sols = {name: m.solve(yf, r, u) for name, m in mpcs.items()}
        d, o = sols["daqp"], sols["osqp"]
        assert d.status == "solved" and o.status == "solved"
        worst_move = max(worst_move, float(np.max(np.abs(d.dU - o.dU))))
        assert cost(yf, r, d.dU, d.delta) <= cost(yf, r, o.dU, o.delta) * (1 + 1e-6) + 1e-12
        # DAQP's plan is feasible to rounding: rate limits and bounds (scaled 1e-9)
        assert np.all(np.abs(d.dU) <= np.tile(P.du_max, S.N_c) * (1 + 1e-9))
        assert np.all(d.delta >= -1e-9 * (y_max - Y_MIN))
        active_rate += int(np.any(np.abs(np.abs(d.dU[:2]) - P.du_max) < 1e-6))
        x = PHI @ (x - LIN.x0) + GAM @ (d.u - LIN.u0) + LIN.x0
        u = d.u
    assert worst_move < 0.05, worst_move
    assert active_rate > 0  # the rate limit was active: the comparison covered active sets


def test_a_sensitivity_of_another_shape_is_refused_and_an_integer_one_is_taken_as_float():
    mpc = CondensedMPC(S, P.u_min, P.u_max, P.du_max, Y_MIN, Y_MAX, np.rint(G * 1e3).astype(int))
    with pytest.raises(ValueError, match="G must be"):
        mpc.update_model(G[:1])
    mpc.update_model(G)
    np.testing.assert_array_equal(mpc._G, G)  # not truncated to the first G's integers


def test_an_unknown_solver_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown QP solver 'cplex': one of daqp, osqp"):
        replace(S, solver="cplex")


def test_warm_started_daqp_agrees_with_a_cold_start():
    mpc = CondensedMPC(S, P.u_min, P.u_max, P.du_max, Y_MIN, Y_MAX, G)
    r = LIN.C @ LIN.x0 + np.array([3.0, 0.03])
    yf = y_free(LIN.x0, LIN.u0)
    first = mpc.solve(yf, r, LIN.u0)
    again = mpc.solve(yf, r, LIN.u0)  # from the last active set
    cold = CondensedMPC(S, P.u_min, P.u_max, P.du_max, Y_MIN, Y_MAX, G).solve(yf, r, LIN.u0)
    np.testing.assert_allclose(again.dU, cold.dU, rtol=0, atol=1e-9)
    np.testing.assert_allclose(first.dU, cold.dU, rtol=0, atol=1e-9)
    assert again.iterations <= first.iterations


# -- CasADi functions by buffer ------------------------------------------------------------

def _function() -> ca.Function:
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)
    y = ca.vertcat(x[0] * p[0], x[1] * x[2] + p[1], ca.sin(x[2]))
    return ca.Function("f", [x, p], [y, ca.jacobian(y, x)])  # the Jacobian is sparse


def test_compiled_gives_the_functions_values_dense():
    f = _function()
    c = Compiled(f)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, p = rng.normal(size=3), rng.normal(size=2)
        y, J = c(x, p)
        want_y, want_J = f(x, p)
        np.testing.assert_array_equal(y, np.array(want_y).reshape(-1))
        np.testing.assert_array_equal(J, np.array(want_J))  # zeros where f stores none
        assert y.shape == (3,) and J.shape == (3, 3)


def test_compiled_copies_have_buffers_of_their_own():
    c = Compiled(_function())
    twin = copy.deepcopy(c)
    y1 = c(np.ones(3), np.ones(2))[0].copy()
    twin(np.full(3, 2.0), np.full(2, 2.0))
    np.testing.assert_array_equal(c.outputs[0], y1)  # the copy wrote into its own arrays


def test_compiled_refuses_a_sparse_input_and_a_wrong_length():
    x = ca.SX.sym("x", ca.Sparsity.diag(2))
    with pytest.raises(ValueError, match="every input must be dense"):
        Compiled(ca.Function("g", [x], [ca.sum1(ca.sum2(x))]))
    c = Compiled(_function())
    with pytest.raises(ValueError, match="input 0 takes 3 values, got 4"):
        c(np.ones(4), np.ones(2))
    with pytest.raises(ValueError, match="input 0 takes 3 values, got 1"):
        c(np.ones(1), np.ones(2))  # never spread across the input


def test_the_sdk_imports_casadi_and_osqp_only_for_the_controllers_that_use_them():
    """Every sandbox start imports the SDK: CasADi (0.2 s) and OSQP with its code generator
    (0.09 s) wait until a controller asks for them."""
    import subprocess
    import sys

    probe = ("import sys, cloudapc.sdk; print(sorted(m for m in ('casadi', 'osqp') "
             "if m in sys.modules)); cloudapc.sdk.Compiled; print('casadi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["[]", "True"], out
