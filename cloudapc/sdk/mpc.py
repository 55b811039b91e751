"""A condensed MPC quadratic programme, shared by linear and linearised (RTI) MPC.

The problem is the seed's (section 4.2, eq. MPC problem): over ``N_p`` predictions and ``N_c``
moves, each held for ``N_b`` samples,

    min  sum_j (r - y_j)' Q (r - y_j) + sum_i du_i' R du_i + delta' Psi delta
    s.t. |du_i| <= du_max,  u_min <= u_i <= u_max            (hard)
         y_min - delta <= y_j <= y_max + delta,  delta >= 0   (soft, one slack per output)

with predictions linear in the moves, ``Y = y_free + G dU``: constant ``G`` for linear MPC, the
Jacobian along the current guess for a real-time iteration of nonlinear MPC. Internally moves are
scaled by the rate limit and the slack by a thousandth of each output's range, so that the
seed's weights (which span fourteen decades) give the solver a well-conditioned problem
(:mod:`cloudapc.sdk.mpc_qp` holds the scales and the QP's other parts). The QP is dense (12
variables for the seed's horizons) and solved by DAQP by default, or by OSQP
(``MPCSettings.solver``; :mod:`cloudapc.sdk.qp` says when each fits).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from cloudapc.sdk.mpc_qp import (
    CondensedCost,
    ConstraintRows,
    MPCSettings,
    Scaling,
    SolverStats,
)
from cloudapc.sdk.qp import USABLE, make_solver

__all__ = ["CondensedMPC", "MPCSettings", "MPCSolution", "blocking_matrix", "linear_prediction"]


def blocking_matrix(N_p: int, N_c: int, N_b: int, n_u: int) -> np.ndarray:
    """``M (n_u N_p, n_u N_c)`` with ``U_j - u_prev = sum_{i <= j // N_b} dU_i``: the input at
    prediction ``j`` from the moves; after the last move the input is held."""
    M = np.zeros((n_u * N_p, n_u * N_c))
    eye = np.eye(n_u)
    for j in range(N_p):
        for i in range(min(j // N_b, N_c - 1) + 1):
            M[j * n_u:(j + 1) * n_u, i * n_u:(i + 1) * n_u] = eye
    return M


def linear_prediction(
    Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray, N_p: int
) -> tuple[np.ndarray, np.ndarray]:
    """``F (n_y N_p, n_x)`` and ``H (n_y N_p, n_u N_p)`` with ``Y = F x0 + H U`` for the
    predictions ``y(1..N_p)`` of ``x(k+1) = Phi x + Gamma u(k)``, ``y = C x``."""
    n_x, n_u = Gamma.shape
    n_y = C.shape[0]
    F = np.zeros((n_y * N_p, n_x))
    H = np.zeros((n_y * N_p, n_u * N_p))
    powers = [np.eye(n_x)]
    for _ in range(N_p):
        powers.append(Phi @ powers[-1])
    for j in range(N_p):  # row block j is y(j+1)
        F[j * n_y:(j + 1) * n_y] = C @ powers[j + 1]
        for i in range(j + 1):
            H[j * n_y:(j + 1) * n_y, i * n_u:(i + 1) * n_u] = C @ powers[j - i] @ Gamma
    return F, H


@dataclass(frozen=True, slots=True)
class MPCSolution:
    """A solved step: the move to apply, the whole move plan, the slack and solver figures."""

    u: np.ndarray
    dU: np.ndarray
    delta: np.ndarray
    status: str
    iterations: int
    solve_time_s: float


class CondensedMPC:
    """Builds the QP once (fixed sparsity); each :meth:`solve` only updates numbers.

    Its parts (:mod:`cloudapc.sdk.mpc_qp`): the limits and scales, the cost, the constraint rows,
    the solver's workspace and its statistics.
    """

    def __init__(
        self, settings: MPCSettings, u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray,
        y_min: np.ndarray, y_max: np.ndarray, G: np.ndarray,
    ) -> None:
        s = settings
        self.settings = s
        self.n_u = len(u_min)
        self.n_y = len(y_min)
        n_u, n_y = self.n_u, self.n_y
        if G.shape != (n_y * s.N_p, n_u * s.N_c):
            raise ValueError(f"G must be ({n_y * s.N_p}, {n_u * s.N_c}), got {G.shape}")
        for name, v, n in (("Q", s.Q, n_y), ("R", s.R, n_u), ("Psi", s.Psi, n_y)):
            if len(v) != n:
                raise ValueError(f"{name} needs {n} weights, got {len(v)}")
        self.n_dU = n_u * s.N_c
        self.n_z = self.n_dU + n_y
        self.scaling = Scaling.of(s, u_min, u_max, du_max, y_min, y_max)
        self._cost = CondensedCost(s, n_u, n_y)
        self._rows = ConstraintRows(s, n_u, n_y, self.scaling)
        self._write_model(G)
        lower, upper = self._rows.bounds(np.zeros(n_y * s.N_p), np.zeros(n_u),
                                         *self.scaling.move_box(np.zeros(n_u)), self.scaling)
        self._qp = make_solver(s.solver, self._cost.P, self._rows.A, lower, upper, s.eps,
                               s.max_iter)
        self._G = np.array(G, dtype=float)  # a float copy: update_model writes into it
        self.stats = SolverStats()

    @property
    def statuses(self) -> Counter[str]:
        """How many solves ended with each status."""
        return self.stats.statuses

    @property
    def solve_times_s(self) -> list[float]:
        """The solver's own solve time of every solve."""
        return self.stats.solve_times_s

    def _write_model(self, G: np.ndarray) -> None:
        """Write the blocks of ``P`` and ``A`` that depend on ``G`` and the scales, in place."""
        Gs = self.scaling.per_scaled_move(G)
        self._cost.write(Gs, self.scaling)
        self._rows.write_outputs(Gs / self.scaling.s_y[:, None])

    def set_limits(self, u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray) -> None:
        """New MV bounds and rate limits (the platform's ``constraints`` verb)."""
        self.scaling = Scaling.of(self.settings, u_min, u_max, du_max, self.scaling.y_min,
                                  self.scaling.y_max)
        self.update_model(self._G)

    def update_model(self, G: np.ndarray) -> None:
        """New prediction sensitivities (RTI: the Jacobian along the current guess)."""
        if np.shape(G) != self._G.shape:
            raise ValueError(f"G must be {self._G.shape}, got {np.shape(G)}")
        self._write_model(G)
        self._qp.update_matrices(self._cost.P, self._rows.A)
        self._G[...] = G  # a copy: the caller may reuse its array

    def solve(self, y_free: np.ndarray, r: np.ndarray, u_prev: np.ndarray) -> MPCSolution:
        """Solve for predictions ``Y = y_free + G dU`` (``y_free (n_y N_p)``) to set-point ``r``."""
        e0 = (np.asarray(r, float)[None, :] - y_free.reshape(-1, self.n_y)).ravel()
        q = self._cost.linear(e0)
        lo, hi = self.scaling.move_box(u_prev)
        lower, upper = self._rows.bounds(y_free, u_prev, lo, hi, self.scaling)
        res = self._qp.solve(q, lower, upper)
        self.stats.record(res)
        z = res.z
        # OSQP at its iteration limit still gives an approximate solution (USABLE), and the move
        # is clipped into the hard limits below; DAQP gives none there (it holds the input), nor
        # is an infeasibility certificate a solution
        if res.status not in USABLE or z is None or not math.isfinite(float(z.sum())):
            z = np.zeros(self.n_z)  # hold the input (within the limits)
        dU, delta = self.scaling.unscale(z)
        u = np.minimum(np.maximum(u_prev + dU[: self.n_u], lo), hi)
        return MPCSolution(u=u, dU=dU, delta=delta, status=res.status,
                           iterations=res.iterations, solve_time_s=res.solve_time_s)
