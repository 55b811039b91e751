"""The safety layer on site: every real move is checked and clamped before the plant sees it."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

#: Relative slack on the bounds, so that a move computed exactly at a limit is not a clamp.
TOLERANCE = 1e-9


class Limits(Protocol):
    """MV limits as the site sets them (``cloudapc.protocol.ConstraintsUpdate``)."""

    @property
    def u_min(self) -> Sequence[float]: ...
    @property
    def u_max(self) -> Sequence[float]: ...
    @property
    def du_max(self) -> Sequence[float]: ...


@dataclass(slots=True)
class SafetyLayer:
    """Clamps moves to ``[u_min, u_max]`` and to ``du_max`` from the applied input, both ways."""

    u_min: list[float]
    u_max: list[float]
    du_max: list[float]

    def set_limits(self, limits: Limits) -> None:
        """New MV limits from now on (the site's; every copy of the safety layer takes the
        same)."""
        self.u_min, self.u_max = list(limits.u_min), list(limits.u_max)
        self.du_max = list(limits.du_max)

    def valid(self, u: Sequence[float] | None) -> str | None:
        """None if ``u`` is a usable move; otherwise why not (a fault of the controller)."""
        if u is None:
            return "no move"
        if len(u) != len(self.u_min):
            return f"a move needs {len(self.u_min)} values, got {len(u)}"
        finite = True
        for v in u:  # floats first: the ABC check below is slow, and a move is floats
            if type(v) is not float and (not isinstance(v, numbers.Real) or isinstance(v, bool)):
                return "the move holds something other than numbers"
            finite = finite and math.isfinite(v)
        return None if finite else "the move holds a non-finite value"

    def clamp(self, u: Sequence[float], u_prev: Sequence[float]) -> tuple[list[float], bool]:
        """The move limited to bounds and rate limits; the flag tells whether it was clamped.
        A move that is not :meth:`valid` is replaced by ``u_prev`` (limited too), flagged."""
        if self.valid(u_prev) is not None:
            raise ValueError(f"the input applied last is not usable ({u_prev}): the site "
                             f"keeps only finite positions")
        if self.valid(u) is not None:
            return list(u_prev), True  # u_prev is what was applied
        out: list[float] = []
        clamped = False
        for v, p, lo, hi, du in zip(u, u_prev, self.u_min, self.u_max, self.du_max, strict=True):
            low = min(max(lo, p - du), p + du)
            high = max(min(hi, p + du), p - du)
            tol = TOLERANCE * max(1.0, abs(hi - lo))
            if v < low - tol or v > high + tol:
                clamped = True
            out.append(min(max(v, low), high))
        return out, clamped
