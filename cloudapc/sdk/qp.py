"""The two QP solvers a :class:`~cloudapc.sdk.mpc.CondensedMPC` can use, behind one interface.

Both take the same dense problem,

    min 0.5 z' P z + q' z   s.t.   lower <= A z <= upper,

whose first ``len(z)`` rows of ``A`` are the identity (bounds on ``z`` itself), and both keep their
workspace from one solve to the next.

- ``daqp`` (the default): a dual active-set method (Arnström, Bemporad, Axehill 2022) on the
  dense problem. It solves a small condensed MPC QP to its optimal cost (to rounding) in a few
  iterations, warm-started from the last solve's active set, and a new ``P`` or ``A`` costs one
  small factorisation. Right for dense QPs of tens of variables, which is what condensing
  gives. (Where the optimum is flat, a warm and a cold start may return moves apart by up to
  about 1e-3 m3/h at the same cost.)
- ``osqp``: an operator-splitting method (ADMM) on the sparse problem, accurate to its
  tolerance ``eps``. It scales to large sparse QPs (long horizons left uncondensed, many
  outputs) where a dense factorisation would not pay, but a new ``P`` or ``A`` forces a
  refactorisation, and it may stop short of an active set's exact solution.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import daqp
import numpy as np

#: the solvers by name: MPCSettings.solver
SOLVERS = ("daqp", "osqp")
#: statuses whose solution is used as the move plan (OSQP's own names; DAQP's are mapped to them)
USABLE = frozenset({"solved", "solved inaccurate", "maximum iterations reached"})
#: DAQP's exit flags (https://darnstrom.github.io/daqp/parameters) as statuses
DAQP_STATUS = {1: "solved", 2: "solved", -1: "primal infeasible", -2: "cycling",
               -3: "unbounded", -4: "iteration limit", -5: "nonconvex", -6: "overdetermined"}


@dataclass(frozen=True, slots=True)
class QPResult:
    z: np.ndarray | None
    status: str
    iterations: int
    solve_time_s: float  # the solver's own time, without the Python around it


class QPSolver(Protocol):
    def update_matrices(self, P: np.ndarray, A: np.ndarray) -> None:
        """New ``P`` and ``A`` (same shapes as at setup)."""

    def solve(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QPResult:
        """Solve with a new ``q`` and bounds, warm-started from the last solve."""


def make_solver(name: str, P: np.ndarray, A: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, eps: float, max_iter: int) -> QPSolver:
    if name == "daqp":
        return DaqpSolver(P, A, lower, upper, eps, max_iter)
    if name == "osqp":
        return OsqpSolver(P, A, lower, upper, eps, max_iter)
    raise ValueError(f"unknown QP solver {name!r}: one of {', '.join(SOLVERS)}")


class DaqpSolver:
    """DAQP's workspace: the first ``n`` rows of ``A`` are passed as simple bounds."""

    def __init__(self, P: np.ndarray, A: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 eps: float, max_iter: int) -> None:
        self.n = P.shape[0]
        self._model = daqp.Model()
        self._model.settings = {"primal_tol": eps, "iter_limit": max_iter}
        flag, _ = self._model.setup(P, np.zeros(self.n), A[self.n:], upper, lower)
        if flag < 0:
            raise ValueError(f"DAQP refused the QP at setup (exit flag {flag})")

    def update_matrices(self, P: np.ndarray, A: np.ndarray) -> None:
        flag = self._model.update(H=P, A=A[self.n:])
        if flag < 0:
            raise ValueError(f"DAQP refused the new QP matrices (exit flag {flag})")

    def solve(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QPResult:
        if self._model.update(f=q, bupper=upper, blower=lower) < 0:
            return QPResult(None, "update refused", 0, 0.0)
        x, _, flag, info = self._model.solve()
        status = DAQP_STATUS.get(int(flag), f"exit flag {int(flag)}")
        return QPResult(np.asarray(x) if flag > 0 else None, status, int(info["iterations"]),
                        float(info["solve_time"]))


def _full_csc(M: np.ndarray):  # type: ignore[no-untyped-def]
    """CSC with every entry stored, so that later values can change freely."""
    import scipy.sparse as sp

    m, n = M.shape
    return sp.csc_matrix((M.flatten(order="F"), np.tile(np.arange(m), n),
                          np.arange(0, m * n + 1, m)), shape=(m, n))


def _triu_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of an upper triangle in CSC order (column by column)."""
    cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
    rows = np.concatenate([np.arange(j + 1) for j in range(n)])
    return rows, cols


class OsqpSolver:
    """OSQP's workspace on the problem with every entry of ``P``'s triangle and ``A`` stored."""

    def __init__(self, P: np.ndarray, A: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 eps: float, max_iter: int) -> None:
        import osqp  # imported only by a controller that chose it (with its code generator)
        import scipy.sparse as sp

        n = P.shape[0]
        self._triu = _triu_index(n)
        rows, _ = self._triu
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        P_csc = sp.csc_matrix((P[self._triu], rows, indptr), shape=(n, n))
        self._qp = osqp.OSQP()
        self._qp.setup(P_csc, np.zeros(n), _full_csc(A), lower, upper, verbose=False,
                       eps_abs=eps, eps_rel=eps, max_iter=max_iter, polishing=False,
                       warm_starting=True, adaptive_rho=True)

    def update_matrices(self, P: np.ndarray, A: np.ndarray) -> None:
        self._qp.update(Px=P[self._triu], Ax=A.ravel(order="F"))

    def solve(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QPResult:
        self._qp.update(q=q, l=lower, u=upper)
        res = self._qp.solve(raise_error=False)
        return QPResult(res.x, str(res.info.status), int(res.info.iter),
                        float(res.info.solve_time))
