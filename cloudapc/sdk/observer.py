"""A steady-state Kalman observer on the input-disturbance-augmented model.

Eqs. ss_aug to observer2 of the seed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg import solve_discrete_are

#: ``predict(x, v, u) -> x(k+1)``: a model to replace ``Phi x + Gamma (u + v)`` (nonlinear, say).
Predict = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def augment(Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, ...]:
    """``Phi~ = [[Phi, Gamma], [0, I]]``, ``Gamma~ = [Gamma; 0]``, ``C~ = [C, 0]``,
    ``H = [0; I]`` (eqs. ss_aug, ss_aug2): one disturbance state per input."""
    n_x, n_u = Gamma.shape
    n_y = C.shape[0]
    Phi_a = np.block([[Phi, Gamma], [np.zeros((n_u, n_x)), np.eye(n_u)]])
    Gam_a = np.vstack([Gamma, np.zeros((n_u, n_u))])
    C_a = np.hstack([C, np.zeros((n_y, n_u))])
    H = np.vstack([np.zeros((n_x, n_u)), np.eye(n_u)])
    return Phi_a, Gam_a, C_a, H


def kalman_gain(
    Phi_a: np.ndarray, C_a: np.ndarray, H: np.ndarray, Q_w: np.ndarray, R_n: np.ndarray
) -> np.ndarray:
    """Steady-state filter gain ``L = P C'(C P C' + R_n)^-1``, ``P`` from the discrete Riccati
    equation for process noise ``H w`` (covariance ``Q_w``) and measurement noise ``R_n``."""
    P = solve_discrete_are(Phi_a.T, C_a.T, H @ Q_w @ H.T, R_n)
    return P @ C_a.T @ np.linalg.inv(C_a @ P @ C_a.T + R_n)


class KalmanObserver:
    """Estimates the state ``x`` and the input disturbance ``v`` from ``y`` and the applied ``u``.

    Works in deviation variables about ``(x0, u0)`` with outputs ``y0 = C x0``. Each call of
    :meth:`update` takes the measurement ``y(k)`` and the input ``u(k-1)`` applied since the last
    call: it predicts (eq. observer2, or ``predict`` if given) and corrects (eq. observer1).
    """

    def __init__(
        self, Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray, Q_w: np.ndarray,
        R_n: np.ndarray, x0: np.ndarray, u0: np.ndarray, predict: Predict | None = None,
    ) -> None:
        self.n_x, self.n_u = Gamma.shape
        self.Phi_a, self.Gam_a, self.C_a, self.H = augment(Phi, Gamma, C)
        self.L = kalman_gain(self.Phi_a, self.C_a, self.H, np.atleast_2d(Q_w), np.atleast_2d(R_n))
        self.C = np.asarray(C, dtype=float)
        self.x0 = np.asarray(x0, dtype=float)
        self.u0 = np.asarray(u0, dtype=float)
        self.y0 = self.C @ self.x0
        self.predict = predict
        self.xa = np.zeros(self.n_x + self.n_u)  # posterior, deviation variables
        self.started = False

    @property
    def x(self) -> np.ndarray:
        """State estimate in absolute units."""
        return self.xa[: self.n_x] + self.x0

    @property
    def v(self) -> np.ndarray:
        """Input-disturbance estimate, in input units."""
        return self.xa[self.n_x:].copy()

    def reset(self, y: np.ndarray) -> None:
        """Start from a measurement: states from ``y`` by least squares, no disturbance."""
        dx = np.linalg.lstsq(self.C, np.asarray(y, float) - self.y0, rcond=None)[0]
        self.xa = np.concatenate([dx, np.zeros(self.n_u)])
        self.started = True

    def update(self, y: np.ndarray, u_prev: np.ndarray) -> None:
        y = np.asarray(y, dtype=float)
        if not self.started:
            self.reset(y)
            return
        if self.predict is None:
            prior = self.Phi_a @ self.xa + self.Gam_a @ (np.asarray(u_prev, float) - self.u0)
        else:
            v = self.xa[self.n_x:]
            x_next = self.predict(self.xa[: self.n_x] + self.x0, v, np.asarray(u_prev, float))
            prior = np.concatenate([np.asarray(x_next, float) - self.x0, v])
        innovation = (y - self.y0) - self.C_a @ prior
        self.xa = prior + self.L @ innovation
