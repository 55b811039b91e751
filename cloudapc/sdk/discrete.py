"""Zero-order-hold discretisation (eqs. Phi-discrt and Gam-discrt)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def discretise(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``Phi = e^{A dt}`` and ``Gamma = int_0^dt e^{A s} ds B`` for ``A (n, n)``, ``B (n, m)``.

    The seed writes ``Gamma = A^{-1} (e^{A dt} - I) B``, which needs an invertible ``A``; the
    integral is taken here from the exponential of the block matrix ``[[A, B], [0, 0]] dt``,
    which is the same where ``A`` is invertible and also holds for integrators (``A`` singular).
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A must be ({n}, {n}) to match B {B.shape}, got {A.shape}")
    if not dt > 0:
        raise ValueError("the sample time dt must be positive")
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]
