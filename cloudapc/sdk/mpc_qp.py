"""The parts a :class:`~cloudapc.sdk.mpc.CondensedMPC` poses its QP with, each owning its state.

The QP is over ``z = (dU / S_u, delta / s_delta)``: ``n_u N_c`` scaled moves, then one scaled
slack per output. :class:`Scaling` holds the limits and the scales; :class:`CondensedCost` the
cost ``0.5 z' P z + q' z``; :class:`ConstraintRows` the rows of ``lower <= A z <= upper``;
:class:`SolverStats` what every solve reported. The problem itself is described in
:mod:`cloudapc.sdk.mpc`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from cloudapc.sdk.constraints import move_limits
from cloudapc.sdk.qp import SOLVERS

if TYPE_CHECKING:
    from cloudapc.sdk.qp import QPResult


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


@dataclass(frozen=True, slots=True, eq=False)
class Scaling:
    """The MV and CV limits, and the scales that give the solver a well-conditioned problem.

    Moves are scaled by the rate limit (and, in :class:`CondensedCost`, the cost, so that the
    moves' largest curvature is one): the QP's tolerance then means the same whatever the rate
    limits. (Normalising by the slack's curvature instead, far stiffer, solves the moves too
    coarsely under tight rate limits: the loop then cycles.) Each output is scaled by its range
    and its slack by a thousandth of it. ``S_u (n_u N_c)``, ``s_delta (n_y)``, ``s_y (n_y N_p)``.
    """

    u_min: np.ndarray
    u_max: np.ndarray
    du_max: np.ndarray
    y_min: np.ndarray
    y_max: np.ndarray
    S_u: np.ndarray
    s_delta: np.ndarray
    s_y: np.ndarray

    @classmethod
    def of(cls, settings: MPCSettings, u_min: np.ndarray, u_max: np.ndarray,
           du_max: np.ndarray, y_min: np.ndarray, y_max: np.ndarray) -> Scaling:
        """The scales for these limits, over the horizons of ``settings``."""
        u_min, u_max = np.asarray(u_min, float), np.asarray(u_max, float)
        du_max = np.asarray(du_max, float)
        y_min, y_max = np.asarray(y_min, float), np.asarray(y_max, float)
        return cls(u_min=u_min, u_max=u_max, du_max=du_max, y_min=y_min, y_max=y_max,
                   S_u=np.tile(du_max, settings.N_c), s_delta=1e-3 * (y_max - y_min),
                   s_y=np.tile(y_max - y_min, settings.N_p))

    def per_scaled_move(self, G: np.ndarray) -> np.ndarray:
        """``G (n_y N_p, n_u N_c)`` with its columns per scaled move rather than per move."""
        return G * self.S_u[None, :]

    def move_box(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The box the first move may take from ``u_prev`` (:func:`move_limits`)."""
        return move_limits(u_prev, self.u_min, self.u_max, self.du_max)

    def unscale(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The moves ``dU (n_u N_c)`` and the slack ``delta (n_y)`` of a QP solution ``z``."""
        n_dU = len(self.S_u)
        return z[:n_dU] * self.S_u, z[n_dU:] * self.s_delta


class CondensedCost:
    """The QP's cost in scaled units, normalised so that the moves' largest curvature is one.

    Owns ``P (n_z, n_z)``, written in place when the model changes, and ``q (n_z)``, written in
    place at every solve (zero on the slack's columns).
    """

    def __init__(self, settings: MPCSettings, n_u: int, n_y: int) -> None:
        s = settings
        n_z = n_u * s.N_c + n_y
        self._Qbar = np.tile(np.asarray(s.Q, float), s.N_p)
        self._Rbar = np.tile(np.asarray(s.R, float), s.N_c)
        self._Psi = np.asarray(s.Psi)
        self.P = np.zeros((n_z, n_z))
        self.q = np.zeros(n_z)
        self._q_map = np.zeros((n_u * s.N_c, n_y * s.N_p))  # q's moves = q_map @ (r - y_free)

    def write(self, Gs: np.ndarray, scaling: Scaling) -> None:
        """The moves' block and the slack's of ``P``, and the map to ``q``, for ``Gs`` (the
        sensitivities per scaled move)."""
        S_u, n_dU = scaling.S_u, len(scaling.S_u)
        # the cost scale follows G: a Jacobian along an extreme state (an NMPC's) can be 1e3
        # times the nominal one, and a scale kept from the first G then left P's moves' block
        # at 1e12, which DAQP refuses as numerically infeasible
        curvature = 2.0 * (np.einsum("ij,i,ij->j", Gs, self._Qbar, Gs) + self._Rbar * S_u ** 2)
        cost_scale = 1.0 / max(float(np.max(curvature)), 1e-300)
        P = self.P
        P[:n_dU, :n_dU] = (2.0 * cost_scale) * (Gs.T @ (self._Qbar[:, None] * Gs))
        P[:n_dU, :n_dU] += np.diag((2.0 * cost_scale) * self._Rbar * S_u ** 2)
        P[n_dU:, n_dU:] = np.diag((2.0 * cost_scale) * self._Psi * scaling.s_delta ** 2)
        self._q_map = (-2.0 * cost_scale) * Gs.T * self._Qbar[None, :]

    def linear(self, e0: np.ndarray) -> np.ndarray:
        """``q`` for the free response's errors ``e0 = r - y_free (n_y N_p)``, in place."""
        self.q[: self._q_map.shape[0]] = self._q_map @ e0
        return self.q


class ConstraintRows:
    """The QP's constraint matrix ``A (n_z + n_u N_c + 2 n_y N_p, n_z)`` and its bounds.

    Rows: the box on ``z``, the MV bounds on the cumulative moves, ``y + delta >= y_min``,
    ``y - delta <= y_max``. The constant blocks and bounds are filled once; the moves' columns of
    the output rows follow the model (:meth:`write_outputs`), the rest of the bounds each solve
    (:meth:`bounds`), both in place.
    """

    def __init__(self, settings: MPCSettings, n_u: int, n_y: int, scaling: Scaling) -> None:
        s = settings
        n_dU = n_u * s.N_c
        n_z = n_dU + n_y
        n_box, n_mv, n_out = n_z, n_dU, n_y * s.N_p
        self._first = slice(0, n_u)  # the first move's box: the bounds too
        self._mv = slice(n_box, n_box + n_mv)
        self._out_lo = slice(n_box + n_mv, n_box + n_mv + n_out)
        self._out_hi = slice(n_box + n_mv + n_out, n_box + n_mv + 2 * n_out)
        self.A = np.zeros((n_box + n_mv + 2 * n_out, n_z))
        self.A[:n_box] = np.eye(n_z)
        self.A[self._mv, :n_dU] = np.kron(np.tril(np.ones((s.N_c, s.N_c))), np.eye(n_u))
        Ey = np.tile(np.eye(n_y), (s.N_p, 1)) * scaling.s_delta[None, :] / scaling.s_y[:, None]
        self.A[self._out_lo, n_dU:] = Ey
        self.A[self._out_hi, n_dU:] = -Ey
        self.lower = np.concatenate([np.full(n_dU, -1.0), np.zeros(n_y), np.zeros(n_mv),
                                     np.zeros(n_out), np.full(n_out, -np.inf)])
        self.upper = np.concatenate([np.full(n_dU, 1.0), np.full(n_y, np.inf),
                                     np.zeros(n_mv), np.full(n_out, np.inf), np.zeros(n_out)])
        self._steps = np.arange(1, s.N_c + 1, dtype=float)[:, None]
        self._y_min_s = np.tile(scaling.y_min, s.N_p) / scaling.s_y
        self._y_max_s = np.tile(scaling.y_max, s.N_p) / scaling.s_y

    def write_outputs(self, Gy: np.ndarray) -> None:
        """The moves' columns of the output rows, for ``Gy`` (per scaled move and output)."""
        n_dU = Gy.shape[1]
        self.A[self._out_lo, :n_dU] = Gy
        self.A[self._out_hi, :n_dU] = Gy

    def bounds(self, y_free: np.ndarray, u_prev: np.ndarray, lo_rate: np.ndarray,
               hi_rate: np.ndarray, scaling: Scaling) -> tuple[np.ndarray, np.ndarray]:
        """The bounds in place, for the move box ``lo_rate, hi_rate`` from ``u_prev``."""
        lower, upper, du_max = self.lower, self.upper, scaling.du_max
        lower[self._first] = (lo_rate - u_prev) / du_max
        upper[self._first] = (hi_rate - u_prev) / du_max
        lo_u = (scaling.u_min - u_prev) / du_max
        hi_u = (scaling.u_max - u_prev) / du_max
        lower[self._mv] = np.minimum(lo_u[None, :], self._steps).ravel()   # always feasible
        upper[self._mv] = np.maximum(hi_u[None, :], -self._steps).ravel()
        y_s = y_free / scaling.s_y
        lower[self._out_lo] = self._y_min_s - y_s
        upper[self._out_hi] = self._y_max_s - y_s
        return lower, upper


@dataclass(slots=True)
class SolverStats:
    """Every solve's status and the solver's own solve time, for benchmarks and reports."""

    statuses: Counter[str] = field(default_factory=Counter)
    solve_times_s: list[float] = field(default_factory=list)

    def record(self, res: QPResult) -> None:
        """Count one solve."""
        self.statuses[res.status] += 1
        self.solve_times_s.append(res.solve_time_s)
