"""Reference vendor: the seed's modified inverse-based controller G_c1 (section 4.2).

Ideal control ``L = G_c G_p = (k/s) I`` gives ``G_c = (k/s) G_p^-1``; for ``G_p = (sI - A)^-1 B``
that is ``k B^-1 - k B^-1 A / s``, a PI matrix (eq. controller_1). Its purely proportional
elements leave a level offset under gain mismatch, so integral action of gain ``k * 33`` is added
to them (eq. controller_2), with ``k = 100``.

Every number is free of the spec's units (docs/scaling.md): ``k`` is a rate, the added integral is
stated through the plant's own ``B``, and the seed's clamp is found in the model, so the law is
the same whether the spec comes in physical or in scaled units.
"""

from __future__ import annotations

import numpy as np

from cloudapc.protocol import Controller, ControllerInfo, PlantSpec, hookimpl
from cloudapc.sdk import FeedbackController

GAIN = 100.0       # k, sets the bandwidth of L = k/s I (rad/h)
#: rad/h: the added integral on error j through input i is ``GAIN * EXTRA_INTEGRAL / B[j, i]``,
#: so that it moves output j's rate by ``3300 / h^2`` times the integrated error through each
#: input. On the surge tank ``B[0, i] = 1``: the seed's 3300 (m3/h)/(m3 h) for both.
EXTRA_INTEGRAL = 33.0
#: Relative size below which an element of the law counts as zero.
_ZERO = 1e-9


def _equilibrated(M: np.ndarray) -> np.ndarray:
    """``M`` with every row, then every column, divided by its largest magnitude: the same
    matrix for ``D1 M D2`` with any positive diagonal ``D1``, ``D2``, so a test of its
    conditioning does not depend on the units."""
    rows = np.abs(M).max(axis=1, keepdims=True)
    if np.any(rows == 0):
        return np.zeros_like(M)
    E = M / rows
    cols = np.abs(E).max(axis=0, keepdims=True)
    return np.zeros_like(M) if np.any(cols == 0) else E / cols


class ModifiedInverse(FeedbackController):
    info = ControllerInfo(name="inverse", version="0.1.0", vendor="Reference Inverse Ltd",
                          price=2.0, bandwidth=GAIN)
    cap_rule = ("q_i", "q_w", "v")

    def design(self, spec: PlantSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        A, B, C = (np.array(m) for m in (spec.linear.A, spec.linear.B, spec.linear.C))
        n = A.shape[0]
        if (B.shape != (n, n) or not np.allclose(C, np.eye(n))
                or np.linalg.cond(_equilibrated(B)) > 1e12):
            raise ValueError("the inverse controller needs a square plant with C = I and an "
                             "invertible B")
        B_inv = np.linalg.inv(B)
        D = GAIN * B_inv                                   # eq. controller_1
        C_int = -GAIN * B_inv @ A
        # C_int[i, j] and GAIN D[i, j] share their units, and D[i, j] B[j, i] is a rate
        proportional_only = ((np.abs(C_int) <= _ZERO * GAIN * np.abs(D))
                             & (np.abs(D * B.T) > _ZERO * GAIN))
        extra = np.divide(GAIN * EXTRA_INTEGRAL, B.T, out=np.zeros_like(B), where=proportional_only)
        return np.zeros((n, n)), np.eye(n), C_int + extra, D  # eq. controller_2


@hookimpl
def cloudapc_controller() -> Controller:
    return ModifiedInverse()
