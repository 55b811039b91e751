"""Performance indices of the seed: eqs. min sse and min sse_du accumulated per horizon on the
hot path, and eq. min sse total over a whole run."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

#: which index a horizon is judged by: eq. min sse, or min sse_du (with the moves' cost)
IndexKind = Literal["sse", "sse_du"]


def sse_per_output(r: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``SSE_i = sum_k (r_i(k) - y_i(k))^2`` for each output (eq. min sse total), ``(n_y,)``."""
    e = np.asarray(r, dtype=float) - np.asarray(y, dtype=float)
    return np.sum(e * e, axis=0)


@dataclass(slots=True)
class IndexAccumulator:
    """Accumulates one vendor's index over one horizon, sample by sample (the hot path).

    ``W_e (n_y,)`` and ``W_u (n_u,)`` are the diagonals of the weighting matrices. ``Psi
    (n_y,)`` weighs an output's excursion past its hard bound, squared, per sample (the MPCs'
    slack penalty): it enters the index as ``excursion``. Without ``Psi`` an excursion is a
    violation instead (the conformance kit's experiments).
    """

    W_e: tuple[float, ...]
    W_u: tuple[float, ...]
    Psi: tuple[float, ...] = ()
    error: float = 0.0
    moves: float = 0.0
    excursion: float = 0.0
    violations: int = 0
    faults: list[str] = field(default_factory=list)

    def add(self, r: list[float], y: list[float], du: list[float]) -> None:
        self.error += sum(w * (a - b) ** 2 for w, a, b in zip(self.W_e, r, y, strict=True))
        self.moves += sum(w * m * m for w, m in zip(self.W_u, du, strict=True))

    def outside(self, y: list[float], lo: list[float], hi: list[float]) -> None:
        """Count an output outside its hard bounds: by how far, or as a violation."""
        over = [max(0.0, v - h, l_ - v) if v == v else math.inf  # NaN: past any bound
                for v, l_, h in zip(y, lo, hi, strict=True)]
        if not any(over):
            return
        if self.Psi:
            self.excursion += sum(p * o * o for p, o in zip(self.Psi, over, strict=True))
        else:
            self.violations += 1

    def reset(self) -> None:
        self.error = self.moves = self.excursion = 0.0
        self.violations = 0
        self.faults = []
