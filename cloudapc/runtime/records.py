"""A finished run's arrays and figures (the competition loop, ``loop.py``, fills them; the
reports read them); its events and horizons are ``cloudapc/records.py``'s."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cloudapc.indices import sse_per_output
from cloudapc.records import Event, HorizonRecord
from cloudapc.scenarios import Scenario


@dataclass
class RunResult:
    """A finished run. Arrays: ``t (N+1,)``, ``y, r (N+1, n_y)``, ``u (N, n_u)``,
    ``d (N, n_d)``; ``active[k]`` drove sample ``k``. Shadow arrays per controller likewise."""

    scenario: Scenario
    controllers: list[str]
    t: np.ndarray
    y: np.ndarray
    r: np.ndarray
    u: np.ndarray
    d: np.ndarray
    active: list[str]
    shadow_y: dict[str, np.ndarray]
    shadow_u: dict[str, np.ndarray]
    horizons: list[HorizonRecord]
    events: list[Event]
    timings_ns: dict[str, dict[str, list[int]]] = field(default_factory=dict)
    wall_s: float = 0.0
    hosting: dict[str, str] = field(default_factory=dict)
    logs: dict[str, list[str]] = field(default_factory=dict)
    #: what the site used as measurements ``(N+1, n_y)`` (readings, or its estimate where a
    #: sensor was faulty; the last row is checked too, but no controller acts on it any more)
    #: and the disturbance that drove the shadows ``(N, n_d)`` (measured or the observer's)
    y_site: np.ndarray | None = None
    d_shadow: np.ndarray | None = None
    #: the input gains as the selector calibrated them after each reading ``(N, n_u)``, and
    #: their standard deviations (docs/calibration.md); None where it did not calibrate
    gains: np.ndarray | None = None
    gains_std: np.ndarray | None = None

    @property
    def sse(self) -> np.ndarray:
        """Per-output SSE over samples 1..N on the real plant (eq. min sse total), ``(n_y,)``;
        over those the run has (a cloud that took a site's run up mid-way has no earlier
        ones)."""
        seen = np.isfinite(self.y[1:]).all(axis=1)
        return sse_per_output(self.r[1:][seen], self.y[1:][seen])

    @property
    def sse_total(self) -> float:
        """The whole run's index, weighted with W_e (eq. min sse over the run)."""
        return float(np.dot(self.sse, self.scenario.W_e))

    @property
    def max_move(self) -> np.ndarray:
        """Largest applied change of each input between two samples, ``(n_u,)``."""
        u_all = np.vstack([self.scenario.model.u_nominal, self.u])
        return np.abs(np.diff(u_all, axis=0)).max(axis=0)

    def count(self, kind: str) -> int:
        return sum(1 for e in self.events if e.kind == kind)

    @property
    def fallback(self) -> list[tuple[float, float]]:
        """``[(start, end), ...]`` in the plant's time unit: each stretch the local PI drove the
        real plant after a fallback, until a handover gave it back (or the run ended)."""
        dt, out, start = self.scenario.model.dt, [], None
        for e in self.events:
            if e.kind == "fallback" and start is None:
                start = e.k
            elif e.kind == "handover" and start is not None:
                out.append((start * dt, e.k * dt))
                start = None
        if start is not None:
            out.append((start * dt, len(self.active) * dt))
        return out

    @property
    def agreement(self) -> float | None:
        """The share of horizons whose shadow winner the oracle agreed with, over those it
        could judge; None without an oracle."""
        said = [h.oracle.agrees for h in self.horizons
                if h.oracle is not None and h.oracle.agrees is not None]
        return sum(said) / len(said) if said else None

    @property
    def regret(self) -> float | None:
        """The platform's real index less the oracle's best, summed over the horizons."""
        each = [h.oracle.regret for h in self.horizons
                if h.oracle is not None and h.oracle.regret is not None]
        return float(sum(each)) if each else None

    @property
    def selected(self) -> list[str]:
        """The controller that ran each horizon (most of it, after a mid-horizon fallback)."""
        return [h.active for h in self.horizons]
