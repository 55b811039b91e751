"""A discrete state-space feedback controller with back-initialisation and anti-windup."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cloudapc.sdk.constraints import clamp_move
from cloudapc.sdk.discrete import discretise

#: ``limit(u, e) -> (u, clipped)``: an extra rule on the raw move ``u`` for error ``e``, applied
#: before the bounds and rate limits.
ExtraLimit = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, bool]]


def pi_matrix(
    K: np.ndarray, a: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State-space form of a matrix of PI elements ``G_ij(s) = K_ij (s + a_ij) / s``.

    One integrator per error: ``x' = e``, ``u = C x + D e`` with ``C_ij = K_ij a_ij`` and
    ``D = K``. Returns ``(A, B, C, D)``; the seed's G_c_local (eq. controller_3) and G_c1
    (eq. controller_2) are both of this form.
    """
    K = np.asarray(K, dtype=float)
    a = np.asarray(a, dtype=float)
    if K.shape != a.shape or K.ndim != 2:
        raise ValueError("K and a must be matrices of one shape")
    n_e = K.shape[1]
    return np.zeros((n_e, n_e)), np.eye(n_e), K * a, K.copy()


@dataclass
class StateSpaceController:
    """``x(k+1) = Phi x(k) + Gamma e(k)``, ``u(k) = C x(k) + D e(k)`` (eqs. cntrl_ss_d1, _d2).

    ``e = r - y``. The move is clamped to the MV bounds and rate limits (and ``extra_limit``);
    while it is clamped, the integration that feeds it is frozen (seed 3.4, see :meth:`step`).
    ``dt`` is in the plant's time unit.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    u_min: np.ndarray
    u_max: np.ndarray
    du_max: np.ndarray
    extra_limit: ExtraLimit | None = None
    Phi: np.ndarray = field(init=False)
    Gamma: np.ndarray = field(init=False)
    C_pinv: np.ndarray = field(init=False)
    x: np.ndarray = field(init=False)
    _feeds: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.C = np.atleast_2d(np.asarray(self.C, dtype=float))
        self.D = np.atleast_2d(np.asarray(self.D, dtype=float))
        self.Phi, self.Gamma = discretise(self.A, self.B, self.dt)
        n_u, n_x = self.C.shape
        if self.D.shape != (n_u, self.B.shape[1]):
            raise ValueError(f"D must be ({n_u}, {self.B.shape[1]}), got {self.D.shape}")
        for name in ("u_min", "u_max", "du_max"):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (n_u,):
                raise ValueError(f"{name} needs {n_u} values")
            setattr(self, name, v)
        self.C_pinv = np.linalg.pinv(self.C)
        self._feeds = np.abs(self.C) > 0          # (n_u, n_x): state j drives input i
        self.x = np.zeros(n_x)

    def back_initialise(self, u_prev: np.ndarray, e: np.ndarray) -> None:
        """Set the state so that this sample's unclamped move equals ``u_prev`` for error ``e``.

        eq. cntrl_ss_init, with the sign that follows from ``u = C x + D e``:
        ``x(k) = C^+ (u(k-1) - D e(k))``.
        """
        self.x = self.C_pinv @ (np.asarray(u_prev, dtype=float) - self.D @ np.asarray(e, float))

    def step(self, e: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, bool]:
        """The move for error ``e`` after the input ``u_prev``; the flag tells if it was clamped.

        Anti-windup (seed 3.4, "Gamma set to zero"): the states that feed a clipped input stop
        integrating. For a decoupled PI that freezes only the clipped loop's integrator; for a
        coupled law such as the inverse controller, whose every state feeds every input, it
        freezes them all, as the seed has it.
        """
        raw = self.C @ self.x + self.D @ e
        capped = raw
        if self.extra_limit is not None:  # before the rate limit, so that it cannot break it
            capped, _ = self.extra_limit(raw, e)
        u, _ = clamp_move(capped, u_prev, self.u_min, self.u_max, self.du_max)
        clipped_inputs = u != raw
        if not clipped_inputs.any():
            self.x = self.Phi @ self.x + self.Gamma @ e
            return u, False
        running = ~self._feeds[clipped_inputs].any(axis=0)
        if running.any():
            self.x = np.where(running, self.Phi @ self.x + self.Gamma @ e, self.x)
        return u, True

    def set_limits(self, u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray) -> None:
        self.u_min, self.u_max, self.du_max = (np.asarray(v, dtype=float) for v in
                                               (u_min, u_max, du_max))
