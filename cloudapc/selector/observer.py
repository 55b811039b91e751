"""The selector's disturbance observer, for a site that does not measure its disturbance.

Seed 3.2: "if they are not [measured], an estimate thereof would need to be determined by the
selector through the use of an observer". An extended Kalman filter on the plant model with the
disturbance appended to the state as a random walk, ``z = (x, d)``:

    x(k+1) = RK4(x(k), u(k), d(k)),   d(k+1) = d(k) + w_d,   y(k) = x(k)[output_states]

driven by the inputs the plant really received and corrected by its measurements. The estimate
of ``d(k)`` after ``y(k)`` drives every shadow copy over sample ``k``. docs/case-study.md.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from cloudapc.model import PlantModel

#: Standard deviations as shares of each signal's range: per-sample model error of a state, the
#: per-sample random-walk step of a disturbance, a measurement's noise. The disturbance's step
#: sets how fast the estimate follows (a few samples for the surge tank's feed density).
STATE_SHARE = 1e-4
DISTURBANCE_SHARE = 2e-2
MEASUREMENT_SHARE = 1e-3


class DisturbanceObserver:
    """Each sample: :meth:`predict` with the input the plant received over the last one, then
    :meth:`correct` with the site's measurements (skipped while one is not trusted); ``d`` is
    the estimate for this sample."""

    def __init__(self, model: PlantModel, x0: Sequence[float] | None = None,
                 d0: Sequence[float] | None = None) -> None:
        self.model = model
        n_x, n_d = model.n_x, model.n_d
        x = ca.SX.sym("x", n_x)
        u = ca.SX.sym("u", model.n_u)
        d = ca.SX.sym("d", n_d)
        f, h = model.casadi_rhs, model.dt
        k1 = f(x, u, d)
        k2 = f(x + 0.5 * h * k1, u, d)
        k3 = f(x + 0.5 * h * k2, u, d)
        k4 = f(x + h * k3, u, d)
        z = ca.vertcat(x, d)
        z_next = ca.vertcat(x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), d)
        self._step = ca.Function("observer_step", [z, u], [z_next, ca.jacobian(z_next, z)])
        span_x = np.array([s.hi - s.lo for s in model.states])
        span_d = np.array([s.hi - s.lo for s in model.disturbances])
        span_y = span_x[list(model.output_states)]
        self.Q = np.diag(np.concatenate([(STATE_SHARE * span_x) ** 2,
                                         (DISTURBANCE_SHARE * span_d) ** 2]))
        self.R = np.diag((MEASUREMENT_SHARE * span_y) ** 2)
        self.H = np.zeros((model.n_y, n_x + n_d))
        for row, i in enumerate(model.output_states):
            self.H[row, i] = 1.0
        self.lo = np.concatenate([np.full(n_x, -np.inf), model.d_min])
        self.hi = np.concatenate([np.full(n_x, np.inf), model.d_max])
        self.z = np.concatenate([np.asarray(model.x_nominal if x0 is None else x0, float),
                                 np.asarray(model.d_nominal if d0 is None else d0, float)])
        self.P = self.Q * 100.0
        self._n_x = n_x

    @property
    def d(self) -> list[float]:
        """The disturbance estimate now, within the plant's bounds."""
        return self.z[self._n_x:].tolist()

    def predict(self, u_prev: Sequence[float]) -> None:
        """Advance the estimate over the last sample, driven by the input the plant received."""
        z_next, jac = self._step(self.z, list(u_prev))
        F = jac.full()
        self.z = np.clip(z_next.full().ravel(), self.lo, self.hi)
        self.P = F @ self.P @ F.T + self.Q

    def correct(self, y: Sequence[float]) -> None:
        """Correct the estimate with the measurements ``y`` (trusted ones only: the site's)."""
        H = self.H
        S = H @ self.P @ H.T + self.R
        K = np.linalg.solve(S, H @ self.P).T
        self.z = np.clip(self.z + K @ (np.asarray(y, float) - H @ self.z), self.lo, self.hi)
        self.P = (np.eye(len(self.z)) - K @ H) @ self.P
