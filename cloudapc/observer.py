"""The selector's observer of the plant: the disturbance, for a site that does not measure it,
and the uncertain input gains, to calibrate its model from plant data.

Seed 3.2: "if they are not [measured], an estimate thereof would need to be determined by the
selector through the use of an observer". An extended Kalman filter on the plant model with the
disturbance and the calibrated gains appended to the state as random walks, ``z = (x, d, g)``:

    x(k+1) = RK4(x(k), g * u(k), d(k)),  d(k+1) = d(k) + w_d,  g(k+1) = g(k) + w_g,
    y(k) = x(k)[output_states]

driven by the inputs the plant really received and corrected by its measurements; a measured
disturbance is an input of the filter instead of a state. The estimate of ``d(k)`` after
``y(k)`` drives every shadow copy over sample ``k``, and the gains make the shadows' model
(docs/calibration.md). docs/case-study.md.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from cloudapc.model import PlantModel
from cloudapc.sdk.nonlinear import Compiled

#: Standard deviations as shares of each signal's range: per-sample model error of a state, the
#: per-sample random-walk step of a disturbance, a measurement's noise. The disturbance's step
#: sets how fast the estimate follows (a few samples for the surge tank's feed density).
STATE_SHARE = 1e-4
DISTURBANCE_SHARE = 2e-2
MEASUREMENT_SHARE = 1e-3
#: A calibrated gain: its prior standard deviation, its random-walk step per sample (slow: a gain
#: is a property of the plant, not a signal), and the range it is held to.
GAIN_PRIOR = 0.1
GAIN_STEP = 1e-4
GAIN_RANGE = (0.5, 2.0)


class DisturbanceObserver:
    """Each sample: :meth:`predict` with the input the plant received over the last one (and the
    measured disturbance then, when ``estimate_d`` is False), then :meth:`correct` with the
    site's measurements (skipped while one is not trusted); ``d`` is the estimate for this
    sample. ``gains``: the inputs whose gains are calibrated (``gains`` their estimates, 1 for
    the others)."""

    def __init__(self, model: PlantModel, x0: Sequence[float] | None = None,
                 d0: Sequence[float] | None = None, gains: Sequence[int] = (),
                 estimate_d: bool = True) -> None:
        self.model = model
        n_x, n_d = model.n_x, model.n_d
        self.calibrated = tuple(gains)
        self.estimate_d = estimate_d
        x = ca.SX.sym("x", n_x)
        u = ca.SX.sym("u", model.n_u)
        d_in = ca.SX.sym("d_in", n_d)  # the measured disturbance, when it is measured
        d = ca.SX.sym("d", n_d) if estimate_d else d_in
        g = ca.SX.sym("g", len(self.calibrated))
        gain = [g[self.calibrated.index(j)] if j in self.calibrated else 1 for j in
                range(model.n_u)]
        f, h = model.casadi_rhs, model.dt
        ug = ca.vertcat(*[gain[j] * u[j] for j in range(model.n_u)])
        k1 = f(x, ug, d)
        k2 = f(x + 0.5 * h * k1, ug, d)
        k3 = f(x + 0.5 * h * k2, ug, d)
        k4 = f(x + h * k3, ug, d)
        x_next = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        z = ca.vertcat(x, d, g) if estimate_d else ca.vertcat(x, g)
        z_next = ca.vertcat(x_next, d, g) if estimate_d else ca.vertcat(x_next, g)
        # called through its buffers on arrays allocated once: converting a DM per argument
        # and the Jacobian back cost more than the step itself (issue 16)
        self._step = Compiled(ca.Function("observer_step", [z, u, d_in],
                                          [z_next, ca.jacobian(z_next, z)]))
        span_x = np.array([s.hi - s.lo for s in model.states])
        span_d = np.array([s.hi - s.lo for s in model.disturbances] if estimate_d else [])
        span_y = span_x[list(model.output_states)]
        n_g = len(self.calibrated)
        self.Q = np.diag(np.concatenate([(STATE_SHARE * span_x) ** 2,
                                         (DISTURBANCE_SHARE * span_d) ** 2,
                                         np.full(n_g, GAIN_STEP ** 2)]))
        self.R = np.diag((MEASUREMENT_SHARE * span_y) ** 2)
        n_z = len(self.Q)
        self.H = np.zeros((model.n_y, n_z))
        for row, i in enumerate(model.output_states):
            self.H[row, i] = 1.0
        d_lo, d_hi = (model.d_min, model.d_max) if estimate_d else ([], [])
        self.lo = np.concatenate([np.full(n_x, -np.inf), d_lo, np.full(n_g, GAIN_RANGE[0])])
        self.hi = np.concatenate([np.full(n_x, np.inf), d_hi, np.full(n_g, GAIN_RANGE[1])])
        x_start = np.asarray(model.x_nominal if x0 is None else x0, float)
        self._d = np.asarray(model.d_nominal if d0 is None else d0, float)
        self.z = np.concatenate([x_start, self._d if estimate_d else [], np.ones(n_g)])
        self.P = self.Q * 100.0
        self.P[n_z - n_g:, n_z - n_g:] = np.eye(n_g) * GAIN_PRIOR ** 2
        self._n_x, self._n_g = n_x, n_g

    @property
    def d(self) -> list[float]:
        """The disturbance estimate now, within the plant's bounds (the measured one, when it
        is measured)."""
        if not self.estimate_d:
            return self._d.tolist()
        return self.z[self._n_x:self._n_x + self.model.n_d].tolist()

    @property
    def gains(self) -> list[float]:
        """Every input's gain as estimated (1 where it is not calibrated)."""
        out = [1.0] * self.model.n_u
        for i, j in enumerate(self.calibrated):
            out[j] = float(self.z[len(self.z) - self._n_g + i])
        return out

    @property
    def gain_std(self) -> list[float]:
        """The standard deviation of each calibrated gain's estimate (0 where none is)."""
        out = [0.0] * self.model.n_u
        n = len(self.z)
        for i, j in enumerate(self.calibrated):
            out[j] = float(np.sqrt(self.P[n - self._n_g + i, n - self._n_g + i]))
        return out

    def predict(self, u_prev: Sequence[float], d_prev: Sequence[float] | None = None) -> None:
        """Advance the estimate over the last sample, driven by the input the plant received
        (and, when the disturbance is measured, the disturbance over it)."""
        if not self.estimate_d:
            if d_prev is None:
                raise ValueError("a measured disturbance drives the prediction: give d_prev")
            self._d = np.asarray(d_prev, float)
        z_next, F = self._step(self.z, u_prev, self._d)  # the function's own arrays
        self.z = np.clip(z_next, self.lo, self.hi)
        self.P = F @ self.P @ F.T + self.Q

    def correct(self, y: Sequence[float], freeze_gains: bool = False) -> None:
        """Correct the estimate with the measurements ``y`` (trusted ones only: the site's).
        ``freeze_gains``: leave the gains as they are (while a site fault is active, what the
        plant does is not what the model says for a reason no gain explains)."""
        H = self.H
        S = H @ self.P @ H.T + self.R
        K = np.linalg.solve(S, H @ self.P).T
        if freeze_gains and self._n_g:  # the gains unmoved
            K[len(self.z) - self._n_g:, :] = 0.0
        self.z = np.clip(self.z + K @ (np.asarray(y, float) - H @ self.z), self.lo, self.hi)
        A = np.eye(len(self.z)) - K @ H
        if self._n_g:  # the Joseph form: stays positive with slow, nearly certain gains, and
            P = A @ self.P @ A.T + K @ self.R @ K.T  # holds for a K that is not the optimal one
            self.P = 0.5 * (P + P.T)
        else:  # the disturbance alone: the short form, as the figures were measured with
            self.P = A @ self.P


class DisturbanceTracker:
    """The disturbance over the current sample as the site's readings tell it: measured, or
    estimated by a :class:`DisturbanceObserver` (which also calibrates the ``gains``, given any).
    Both halves of the loop keep one from the same readings: the site for its checks'
    predictions, the selector for its shadows (and its calibrated model)."""

    def __init__(self, model: PlantModel, gains: Sequence[int], measured: bool) -> None:
        self.observer = (DisturbanceObserver(model, gains=gains, estimate_d=not measured)
                         if gains or not measured else None)
        self.d = model.d_nominal.tolist()

    @property
    def calibrated(self) -> bool:
        return self.observer is not None and bool(self.observer.calibrated)

    def sense(self, k: int, y: Sequence[float], u_applied: Sequence[float],
              sensor_fault: bool, site_fault: bool, measured: Sequence[float] | None) -> None:
        """The checked reading ``y`` at ``k``: the observer advanced over the last sample with
        ``u_applied`` and corrected (never with the site's stand-in for a faulty reading; the
        gains frozen during any ``site_fault``); ``measured``: the disturbance, where the site
        measures it."""
        obs = self.observer
        if obs is not None:
            if k > 0:
                obs.predict(u_applied, self.d)
            if not sensor_fault:
                obs.correct(y, freeze_gains=site_fault)
        if measured is not None:
            self.d = list(measured)
        elif obs is not None:
            self.d = obs.d
