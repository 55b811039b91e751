"""A condensed MPC quadratic programme, shared by linear and linearised (RTI) MPC.

The problem is the seed's (section 4.2, eq. MPC problem): over ``N_p`` predictions and ``N_c``
moves, each held for ``N_b`` samples,

    min  sum_j (r - y_j)' Q (r - y_j) + sum_i du_i' R du_i + delta' Psi delta
    s.t. |du_i| <= du_max,  u_min <= u_i <= u_max            (hard)
         y_min - delta <= y_j <= y_max + delta,  delta >= 0   (soft, one slack per output)

with predictions linear in the moves, ``Y = y_free + G dU``: constant ``G`` for linear MPC, the
Jacobian along the current guess for a real-time iteration of nonlinear MPC. Internally moves are
scaled by the rate limit and the slack by a thousandth of each output's range, so that the
seed's weights (which span fourteen decades) give the solver a well-conditioned problem. The
QP is dense (12 variables for the seed's horizons) and solved by DAQP by default, or by OSQP
(``MPCSettings.solver``; :mod:`cloudapc.sdk.qp` says when each fits).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from cloudapc.sdk.constraints import move_limits
from cloudapc.sdk.qp import SOLVERS, USABLE, make_solver


@dataclass(frozen=True, slots=True)
class MPCSettings:
    """Horizons and weights. ``Q`` (per output), ``R`` (per input), ``Psi`` (per output) are the
    diagonals of the seed's weighting matrices. ``eps`` is the solver's tolerance (OSQP's
    absolute and relative one; DAQP's primal feasibility one), in scaled units."""

    N_p: int
    N_c: int
    N_b: int
    Q: tuple[float, ...]
    R: tuple[float, ...]
    Psi: tuple[float, ...]
    eps: float = 1e-6
    max_iter: int = 4000
    solver: str = "daqp"

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown QP solver {self.solver!r}: one of {', '.join(SOLVERS)}")
        if min(self.N_p, self.N_c, self.N_b) < 1:
            raise ValueError("N_p, N_c and N_b must be at least 1")
        if self.N_p < self.N_c * self.N_b:
            raise ValueError("the seed asks N_p >= N_c * N_b")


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
    """Builds the QP once (fixed sparsity); each :meth:`solve` only updates numbers."""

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
        self.u_min, self.u_max = np.asarray(u_min, float), np.asarray(u_max, float)
        self.du_max = np.asarray(du_max, float)
        self.y_min, self.y_max = np.asarray(y_min, float), np.asarray(y_max, float)
        self.n_dU = n_u * s.N_c
        self.n_z = self.n_dU + n_y
        self.s_y = np.tile(self.y_max - self.y_min, s.N_p)           # row scale of outputs
        self.Qbar = np.tile(np.asarray(s.Q, float), s.N_p)
        self.Rbar = np.tile(np.asarray(s.R, float), s.N_c)
        self.T = np.kron(np.tril(np.ones((s.N_c, s.N_c))), np.eye(n_u))  # cumulative moves
        self._P = np.zeros((self.n_z, self.n_z))
        self._set_scales()
        self._A = self._constraint_matrix()
        self._write_model(G)
        lower, upper = self._bounds(np.zeros(n_y * s.N_p), np.zeros(n_u),
                                    *move_limits(np.zeros(n_u), self.u_min, self.u_max,
                                                 self.du_max))
        self._qp = make_solver(s.solver, self._P, self._A, lower, upper, s.eps, s.max_iter)
        self._G = np.array(G, dtype=float)  # a float copy: update_model writes into it
        self._q = np.zeros(self.n_z)
        self.statuses: Counter[str] = Counter()
        self.solve_times_s: list[float] = []  # the solver's own solve time of every solve

    def _constraint_matrix(self) -> np.ndarray:
        """``A`` with its constant blocks; :meth:`_write_model` writes the moves' columns of the
        output rows. Rows: the box on ``z``, the MV bounds, ``y + delta >= y_min``,
        ``y - delta <= y_max``."""
        s, n_y, n_dU = self.settings, self.n_y, self.n_dU
        n_out = n_y * s.N_p
        A = np.zeros((self.n_z + n_dU + 2 * n_out, self.n_z))
        A[: self.n_z] = np.eye(self.n_z)
        A[self.n_z:self.n_z + n_dU, :n_dU] = self.T
        Ey = np.tile(np.eye(n_y), (s.N_p, 1)) * self.s_delta[None, :] / self.s_y[:, None]
        out = self.n_z + n_dU
        A[out:out + n_out, n_dU:] = Ey
        A[out + n_out:, n_dU:] = -Ey
        return A

    def _set_scales(self) -> None:
        """Scale moves by the rate limit (and, in :meth:`_write_model`, the cost, so that the
        moves' largest curvature is one): the QP's tolerance then means the same whatever the
        rate limits. (Normalising by the slack's curvature instead, far stiffer, solves the moves
        too coarsely under tight rate limits: the loop then cycles.) The slack is scaled by a
        thousandth of each range."""
        s, n_y = self.settings, self.n_y
        self.S_u = np.tile(self.du_max, s.N_c)
        self.s_delta = 1e-3 * (self.y_max - self.y_min)
        # constant parts of the constraint bounds, filled once; solve() writes the rest in place
        n_box, n_mv, n_out = self.n_z, self.n_dU, n_y * s.N_p
        self._lower = np.concatenate([np.full(self.n_dU, -1.0), np.zeros(n_y), np.zeros(n_mv),
                                      np.zeros(n_out), np.full(n_out, -np.inf)])
        self._upper = np.concatenate([np.full(self.n_dU, 1.0), np.full(n_y, np.inf),
                                      np.zeros(n_mv), np.full(n_out, np.inf), np.zeros(n_out)])
        self._rows = (slice(0, self.n_u), slice(n_box, n_box + n_mv),
                      slice(n_box + n_mv, n_box + n_mv + n_out),
                      slice(n_box + n_mv + n_out, n_box + n_mv + 2 * n_out))
        self._steps = np.arange(1, s.N_c + 1, dtype=float)[:, None]
        self._y_min_s = np.tile(self.y_min, s.N_p) / self.s_y
        self._y_max_s = np.tile(self.y_max, s.N_p) / self.s_y

    def _write_model(self, G: np.ndarray) -> None:
        """Write the blocks of ``P`` and ``A`` that depend on ``G`` and the scales, in place:
        the moves' block of ``P``, the slack's, and the moves' columns of the output rows."""
        s, n_dU = self.settings, self.n_dU
        Gs = G * self.S_u[None, :]                                      # per scaled move
        # the cost scale follows G: a Jacobian along an extreme state (an NMPC's) can be 1e3
        # times the nominal one, and a scale kept from the first G then left P's moves' block
        # at 1e12, which DAQP refuses as numerically infeasible
        curvature = 2.0 * (np.einsum("ij,i,ij->j", Gs, self.Qbar, Gs) + self.Rbar * self.S_u ** 2)
        self._cost_scale = 1.0 / max(float(np.max(curvature)), 1e-300)
        P = self._P
        P[:n_dU, :n_dU] = (2.0 * self._cost_scale) * (Gs.T @ (self.Qbar[:, None] * Gs))
        P[:n_dU, :n_dU] += np.diag((2.0 * self._cost_scale) * self.Rbar * self.S_u ** 2)
        P[n_dU:, n_dU:] = np.diag(
            (2.0 * self._cost_scale) * np.asarray(s.Psi) * self.s_delta ** 2)
        Gy = Gs / self.s_y[:, None]
        n_out = self.n_y * s.N_p
        out = self.n_z + n_dU
        self._A[out:out + n_out, :n_dU] = Gy
        self._A[out + n_out:, :n_dU] = Gy
        self._q_map = (-2.0 * self._cost_scale) * Gs.T * self.Qbar[None, :]  # q = q_map @ e

    def _bounds(self, y_free: np.ndarray, u_prev: np.ndarray, lo_rate: np.ndarray,
                hi_rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The constraints' bounds in place, for the move box ``lo_rate, hi_rate``."""
        lower, upper = self._lower, self._upper
        first, mv, out_lo, out_hi = self._rows
        lower[first] = (lo_rate - u_prev) / self.du_max       # first move: bounds too
        upper[first] = (hi_rate - u_prev) / self.du_max
        lo_u = (self.u_min - u_prev) / self.du_max
        hi_u = (self.u_max - u_prev) / self.du_max
        lower[mv] = np.minimum(lo_u[None, :], self._steps).ravel()   # always feasible
        upper[mv] = np.maximum(hi_u[None, :], -self._steps).ravel()
        y_s = y_free / self.s_y
        lower[out_lo] = self._y_min_s - y_s
        upper[out_hi] = self._y_max_s - y_s
        return lower, upper

    def set_limits(self, u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray) -> None:
        """New MV bounds and rate limits (the platform's ``constraints`` verb)."""
        self.u_min, self.u_max = np.asarray(u_min, float), np.asarray(u_max, float)
        self.du_max = np.asarray(du_max, float)
        self._set_scales()
        self.update_model(self._G)

    def update_model(self, G: np.ndarray) -> None:
        """New prediction sensitivities (RTI: the Jacobian along the current guess)."""
        if np.shape(G) != self._G.shape:
            raise ValueError(f"G must be {self._G.shape}, got {np.shape(G)}")
        self._write_model(G)
        self._qp.update_matrices(self._P, self._A)
        self._G[...] = G  # a copy: the caller may reuse its array

    def solve(self, y_free: np.ndarray, r: np.ndarray, u_prev: np.ndarray) -> MPCSolution:
        """Solve for predictions ``Y = y_free + G dU`` (``y_free (n_y N_p)``) to set-point ``r``."""
        e0 = (np.asarray(r, float)[None, :] - y_free.reshape(-1, self.n_y)).ravel()
        q = self._q  # zero on the slack's columns
        q[: self.n_dU] = self._q_map @ e0
        lo, hi = move_limits(u_prev, self.u_min, self.u_max, self.du_max)
        lower, upper = self._bounds(y_free, u_prev, lo, hi)
        res = self._qp.solve(q, lower, upper)
        status = res.status
        self.statuses[status] += 1
        self.solve_times_s.append(res.solve_time_s)
        z = res.z
        # OSQP at its iteration limit still gives an approximate solution (USABLE), and the move
        # is clipped into the hard limits below; DAQP gives none there (it holds the input), nor
        # is an infeasibility certificate a solution
        if status not in USABLE or z is None or not math.isfinite(float(z.sum())):
            z = np.zeros(self.n_z)  # hold the input (within the limits)
        dU = z[: self.n_dU] * self.S_u
        u = np.minimum(np.maximum(u_prev + dU[: self.n_u], lo), hi)
        return MPCSolution(u=u, dU=dU, delta=z[self.n_dU:] * self.s_delta, status=status,
                           iterations=res.iterations, solve_time_s=res.solve_time_s)
