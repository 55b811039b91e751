"""Fourth-order Runge-Kutta integration with the input and disturbance held over the sample."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cloudapc.model.base import PlantModel


def rk4_step(
    model: PlantModel, x: Sequence[float], u: Sequence[float], d: Sequence[float], dt: float,
    substeps: int = 1,
) -> list[float]:
    """Advance the state by ``dt`` (the plant's time unit) with ``u`` and ``d`` held (ZOH).

    Fast path for the per-sample loop: lists of floats in and out, no validation.
    """
    h = dt / substeps
    half, sixth = 0.5 * h, h / 6.0  # the same bits as writing them out in each stage
    xs = list(x)
    f = model._rhs
    for _ in range(substeps):
        k1 = f(xs, u, d)
        k2 = f([a + half * b for a, b in zip(xs, k1, strict=True)], u, d)
        k3 = f([a + half * b for a, b in zip(xs, k2, strict=True)], u, d)
        k4 = f([a + h * b for a, b in zip(xs, k3, strict=True)], u, d)
        xs = [a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
              for a, b1, b2, b3, b4 in zip(xs, k1, k2, k3, k4, strict=True)]
    return xs


def simulate(
    model: PlantModel, x0: Sequence[float], u: np.ndarray, d: np.ndarray, dt: float | None = None,
) -> np.ndarray:
    """Open-loop simulation: ``u (N, n_u)``, ``d (N, n_d)`` -> states ``(N + 1, n_x)``."""
    step = model.dt if dt is None else dt
    u = np.asarray(u, dtype=float)
    d = np.asarray(d, dtype=float)
    if u.ndim != 2 or u.shape[1] != model.n_u:
        raise ValueError(f"u must have shape (N, {model.n_u})")
    if d.shape != (u.shape[0], model.n_d):
        raise ValueError(f"d must have shape ({u.shape[0]}, {model.n_d})")
    x = model._vector(x0, model.n_x, "x0").tolist()
    out = [x]
    for k in range(u.shape[0]):
        x = rk4_step(model, x, u[k].tolist(), d[k].tolist(), step)
        out.append(x)
    return np.array(out)
