"""Performance indices of the seed (eqs. min sse, min sse_du and min sse total)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def sse(r: np.ndarray, y: np.ndarray, W: np.ndarray) -> float:
    """``sum_j (r_j - y_j)' W (r_j - y_j)`` over samples; ``r, y (N, n_y)``, ``W`` diagonal
    ``(n_y,)`` (eq. min sse)."""
    e = np.asarray(r, dtype=float) - np.asarray(y, dtype=float)
    return float(np.sum(e * e * np.asarray(W, dtype=float)))


def sse_per_output(r: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``SSE_i = sum_k (r_i(k) - y_i(k))^2`` for each output (eq. min sse total), ``(n_y,)``."""
    e = np.asarray(r, dtype=float) - np.asarray(y, dtype=float)
    return np.sum(e * e, axis=0)


def move_penalty(du: np.ndarray, W_u: np.ndarray) -> float:
    """``sum_j du_j' W_u du_j`` over samples, ``du (N, n_u)`` (the move term of eq. min sse_du)."""
    d = np.asarray(du, dtype=float)
    return float(np.sum(d * d * np.asarray(W_u, dtype=float)))


@dataclass(slots=True)
class IndexAccumulator:
    """Accumulates one vendor's index over one horizon, sample by sample (the hot path).

    ``W_e (n_y,)`` and ``W_u (n_u,)`` are the diagonals of the weighting matrices.
    """

    W_e: tuple[float, ...]
    W_u: tuple[float, ...]
    error: float = 0.0
    moves: float = 0.0
    samples: int = 0
    violations: int = 0
    faults: list[str] = field(default_factory=list)

    def add(self, r: list[float], y: list[float], du: list[float]) -> None:
        self.error += sum(w * (a - b) ** 2 for w, a, b in zip(self.W_e, r, y, strict=True))
        self.moves += sum(w * m * m for w, m in zip(self.W_u, du, strict=True))
        self.samples += 1

    def reset(self) -> None:
        self.error = self.moves = 0.0
        self.samples = self.violations = 0
        self.faults = []
