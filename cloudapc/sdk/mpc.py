"""A condensed MPC quadratic programme on OSQP, shared by linear and linearised (RTI) MPC.

The problem is the seed's (section 4.2, eq. MPC problem): over ``N_p`` predictions and ``N_c``
moves, each held for ``N_b`` samples,

    min  sum_j (r - y_j)' Q (r - y_j) + sum_i du_i' R du_i + delta' Psi delta
    s.t. |du_i| <= du_max,  u_min <= u_i <= u_max            (hard)
         y_min - delta <= y_j <= y_max + delta,  delta >= 0   (soft, one slack per output)

with predictions linear in the moves, ``Y = y_free + G dU``: constant ``G`` for linear MPC, the
Jacobian along the current guess for a real-time iteration of nonlinear MPC. Internally moves are
scaled by the rate limit and the slack by a thousandth of each output's range, so that the
seed's weights (which span fourteen decades) give OSQP a well-conditioned problem.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from cloudapc.sdk.constraints import move_limits

#: OSQP statuses whose iterate is used as the move plan.
USABLE = frozenset({"solved", "solved inaccurate", "maximum iterations reached"})


@dataclass(frozen=True, slots=True)
class MPCSettings:
    """Horizons and weights. ``Q`` (per output), ``R`` (per input), ``Psi`` (per output) are the
    diagonals of the seed's weighting matrices."""

    N_p: int
    N_c: int
    N_b: int
    Q: tuple[float, ...]
    R: tuple[float, ...]
    Psi: tuple[float, ...]
    eps: float = 1e-6
    max_iter: int = 4000

    def __post_init__(self) -> None:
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


def _full_csc(M: np.ndarray) -> sp.csc_matrix:
    """CSC with every entry stored, so that later values can change freely."""
    m, n = M.shape
    return sp.csc_matrix((M.flatten(order="F"), np.tile(np.arange(m), n),
                          np.arange(0, m * n + 1, m)), shape=(m, n))


def _triu_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of an upper triangle in CSC order (column by column)."""
    cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
    rows = np.concatenate([np.arange(j + 1) for j in range(n)])
    return rows, cols


def _triu_csc(P: np.ndarray) -> sp.csc_matrix:
    n = P.shape[0]
    rows, _ = _triu_index(n)
    indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
    return sp.csc_matrix((P[_triu_index(n)], rows, indptr), shape=(n, n))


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
        self._set_scales(G)
        P, A = self._matrices(G)
        P = P * self._cost_scale
        lower, upper = self._bounds(np.zeros(n_y * s.N_p), np.zeros(n_u))
        self._qp = osqp.OSQP()
        self._qp.setup(_triu_csc(P), np.zeros(self.n_z), _full_csc(A), lower, upper, verbose=False,
                       eps_abs=s.eps, eps_rel=s.eps, max_iter=s.max_iter, polishing=False,
                       warm_starting=True, adaptive_rho=True)
        self._G = G.copy()
        self._triu = _triu_index(self.n_z)
        self.statuses: Counter[str] = Counter()
        self.solve_times_s: list[float] = []  # OSQP's own solve time of every solve

    def _set_scales(self, G: np.ndarray) -> None:
        """Scale moves by the rate limit and the cost so that the moves' largest curvature is
        one: OSQP's tolerance then means the same whatever the rate limits. (Normalising by the
        slack's curvature instead, far stiffer, solves the moves too coarsely under tight rate
        limits: the loop then cycles.) The slack is scaled by a thousandth of each range."""
        s, n_y = self.settings, self.n_y
        self.S_u = np.tile(self.du_max, s.N_c)
        Gs = G * self.S_u[None, :]
        curvature = 2.0 * (np.einsum("ij,i,ij->j", Gs, self.Qbar, Gs) + self.Rbar * self.S_u ** 2)
        self._cost_scale = 1.0 / max(float(np.max(curvature)), 1e-300)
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

    def _matrices(self, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s, n_y = self.settings, self.n_y
        Gs = G * self.S_u[None, :]                                      # per scaled move
        P = np.zeros((self.n_z, self.n_z))
        P[: self.n_dU, : self.n_dU] = 2.0 * (Gs.T @ (self.Qbar[:, None] * Gs)
                                             + np.diag(self.Rbar * self.S_u ** 2))
        P[self.n_dU:, self.n_dU:] = 2.0 * np.diag(np.asarray(s.Psi) * self.s_delta ** 2)
        E = np.tile(np.eye(n_y), (s.N_p, 1)) * self.s_delta[None, :]
        Gy = Gs / self.s_y[:, None]
        Ey = E / self.s_y[:, None]
        A = np.vstack([
            np.eye(self.n_z),                                                    # box
            np.hstack([self.T, np.zeros((self.n_dU, n_y))]),                     # MV bounds
            np.hstack([Gy, Ey]),                                         # y + delta >= y_min
            np.hstack([Gy, -Ey]),                                        # y - delta <= y_max
        ])
        self._q_map = -2.0 * Gs.T * self.Qbar[None, :]                # q = q_map @ (R - y_free)
        return P, A

    def _bounds(self, y_free: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lower, upper = self._lower, self._upper
        first, mv, out_lo, out_hi = self._rows
        lo_rate, hi_rate = move_limits(u_prev, self.u_min, self.u_max, self.du_max)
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
        self._set_scales(self._G)
        self.update_model(self._G)

    def update_model(self, G: np.ndarray) -> None:
        """New prediction sensitivities (RTI: the Jacobian along the current guess)."""
        P, A = self._matrices(G)
        P = P * self._cost_scale
        self._qp.update(Px=P[self._triu], Ax=A.ravel(order="F"))
        self._G = G.copy()

    def solve(self, y_free: np.ndarray, r: np.ndarray, u_prev: np.ndarray) -> MPCSolution:
        """Solve for predictions ``Y = y_free + G dU`` (``y_free (n_y N_p)``) to set-point ``r``."""
        e0 = (np.asarray(r, float)[None, :] - y_free.reshape(-1, self.n_y)).ravel()
        q = np.zeros(self.n_z)
        q[: self.n_dU] = (self._q_map @ e0) * self._cost_scale
        lower, upper = self._bounds(y_free, u_prev)
        self._qp.update(q=q, l=lower, u=upper)
        res = self._qp.solve(raise_error=False)
        status = str(res.info.status)
        self.statuses[status] += 1
        self.solve_times_s.append(float(res.info.solve_time))
        z = res.x
        # at the iteration limit the iterate is still an approximate solution, and the move is
        # clipped into the hard limits below; an infeasibility certificate is not a solution
        if status not in USABLE or z is None or not np.all(np.isfinite(z)):
            z = np.zeros(self.n_z)  # hold the input (within the limits)
        dU = z[: self.n_dU] * self.S_u
        lo, hi = move_limits(u_prev, self.u_min, self.u_max, self.du_max)
        u = np.minimum(np.maximum(u_prev + dU[: self.n_u], lo), hi)
        return MPCSolution(u=u, dU=dU, delta=z[self.n_dU:] * self.s_delta, status=status,
                           iterations=int(res.info.iter), solve_time_s=float(res.info.solve_time))
