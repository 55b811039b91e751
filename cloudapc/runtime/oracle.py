"""The oracle, in simulation only (docs/oracle.md): what each controller would really have done.

At every horizon's start each live session keeps a copy of its controller as it is
(:meth:`~cloudapc.market.Session.park`: a sandbox host forks, the site's PI is deep-copied).
At the horizon's end, once the disturbance that really came is known, every copy takes the
plant from the real plant's state at the start, on the *true* plant (its true input gains), with
that disturbance, the set-points and the site's MV limits as they were, for the whole horizon,
all copies in lockstep and each within the tick budget. Scored there as the shadows are scored
on the selector's model, they are the real ranking the shadows tried to predict.

The copies' ticks go through each session's own wire (and its scaling), answered by the copy
while the live controller waits untouched; the live run's figures are the same with the oracle
as without it. A copy that breaks its wire costs the live session too (it is stopped and
restarted, as after any fault). A real plant cannot be run twice: only a simulation has an
oracle.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cloudapc.indices import IndexAccumulator
from cloudapc.market import Budget, Session
from cloudapc.model import PlantModel, output_bounds
from cloudapc.records import OracleRecord
from cloudapc.runtime.pool import broadcast, fan_out
from cloudapc.scenarios import Scenario
from cloudapc.selector import Policy, Score, ShadowCopy, beats, score, select
from cloudapc.site import LOCAL_PI_NAME, SafetyLayer
from cloudapc.wire import Mode, Tick

#: a controller's score from its accumulated index (the loop's: price, rating, flags)
Rate = Callable[[str, IndexAccumulator], Score]


@dataclass(frozen=True, slots=True)
class _Start:
    """The real plant at a horizon's start, as every copy takes it over."""

    k: int
    x: list[float]
    u: list[float]
    active: str          # in control then
    handover: bool       # being handed the plant then: its copy too takes it over
    limits: tuple[list[float], list[float], list[float]]


def value(s: Score) -> float:
    """A score's index without its price: what the plant paid."""
    return s.index + s.move_penalty + s.excursion


class Oracle:
    """Keeps the copies at each horizon's start and replays the horizon at its end."""

    def __init__(self, scenario: Scenario, true_plant: PlantModel, policy: Policy,
                 budget: Budget, d: np.ndarray, r: np.ndarray) -> None:
        """``d`` and ``r``: the scenario's disturbance and set-point at every sample."""
        self.scenario, self.plant, self.policy, self.budget = scenario, true_plant, policy, budget
        self.d, self.r = d, r
        self.bounds = output_bounds(true_plant)
        self.start: _Start | None = None
        self.missing: dict[str, str] = {}

    def park(self, k: int, x: Sequence[float], u: Sequence[float], active: str,
             handover: bool, safety: SafetyLayer, sessions: Sequence[Session],
             absent: dict[str, str]) -> None:
        """At horizon start ``k``: the real plant's state ``x`` and input ``u``, ``active``
        in control (``handover``: being handed the plant), the limits ``safety`` enforces,
        and a copy of every session's controller; ``absent``: the sessions not running, and
        why."""
        self.start = _Start(k, list(x), list(u), active, handover,
                            (list(safety.u_min), list(safety.u_max), list(safety.du_max)))
        self.missing = dict(absent)
        for s in sessions:
            if s.name not in absent:
                why = s.park(self.budget)
                if why is not None:
                    self.missing[s.name] = why

    def replay(self, sessions: Sequence[Session], rate: Rate, shadow_winner: str,
               real: float) -> tuple[OracleRecord, dict[str, str]]:
        """Every kept copy over the horizon on the true plant; the record (``real``: the
        platform's real index over it) and the sessions the replay cost their live
        controller (stopped: why)."""
        st = self.start
        if st is None:
            raise RuntimeError("no horizon start kept: park() comes first")
        missing = dict(self.missing)
        running = []
        for s in sessions:
            if s.name not in missing:
                why = s.unpark(self.budget)
                if why is None:
                    running.append(s)
                else:
                    missing[s.name] = why
        accs = self._run(st, running)
        lost = {}
        for s in running:
            why = s.resume(self.budget)
            if why is not None:
                lost[s.name] = why
        scores = {name: rate(name, acc) for name, acc in accs.items()}
        return self._record(st, scores, missing, shadow_winner, real), lost

    def _run(self, st: _Start, running: list[Session]) -> dict[str, IndexAccumulator]:
        """The horizon, a sample at a time, every copy ticked before any answer is awaited."""
        sc, budget, dt = self.scenario, self.budget, self.plant.dt
        safety = SafetyLayer(*(list(v) for v in st.limits))
        accs = {s.name: IndexAccumulator(sc.W_e, sc.W_u, sc.Psi) for s in running}
        copies = {s.name: ShadowCopy(self.plant, st.x, st.u, self.bounds) for s in running}
        ticking = list(running)
        for k in range(st.k, st.k + sc.horizon_samples):
            limits = sc.limits_from(k)
            if limits is not None:
                safety.set_limits(limits)
                faults = broadcast(ticking, limits, budget)
                for name, fault in faults.items():
                    accs[name].faults.append(f"crash: {fault}")
                ticking = [s for s in ticking if s.name not in faults]
            r = tuple(self.r[k].tolist())
            ticks = {}
            for s in ticking:
                mode: Mode = ("step" if k > st.k or (s.name == st.active and not st.handover)
                              else "handover")
                obs = copies[s.name].observation(k, k * dt, r)
                ticks[s] = Tick(k=k, shadow=None, real=obs, mode=mode)
            answers = fan_out(ticks, budget)
            d, r_next = self.d[k].tolist(), self.r[k + 1].tolist()
            for s in list(ticking):
                res = answers[s.name]
                if res.verdict is not None:
                    accs[s.name].faults.append(f"{res.verdict}: {res.detail}")
                    ticking.remove(s)
                    continue
                copies[s.name].advance(res.u, d, r_next, safety, accs[s.name])
        return accs

    def _record(self, st: _Start, scores: dict[str, Score], missing: dict[str, str],
                shadow_winner: str, real: float) -> OracleRecord:
        if not scores:
            return OracleRecord({}, "", missing, None, real, None)
        winner = select(scores, st.active, LOCAL_PI_NAME, self.policy).winner
        best = scores.get(winner)
        if best is None:  # every replayed copy barred and the fallback itself not replayed
            return OracleRecord(scores, winner, missing, None, real, None)
        mine = scores.get(shadow_winner)
        tie = (mine is not None and mine.eligible and best.eligible
               and not beats(best, mine, self.policy))
        agrees = None if shadow_winner in missing else shadow_winner == winner or tie
        return OracleRecord(scores, winner, missing, agrees, real, real - value(best),
                            None if mine is None else value(mine) - value(best))

    def real_value(self, y: np.ndarray, u: np.ndarray) -> float:
        """The platform's real index over the horizon kept at :meth:`park`: the real plant's
        outputs ``y (N+1, n_y)`` and applied inputs ``u (N, n_u)`` scored as a shadow is,
        without the price."""
        st = self.start
        if st is None:
            raise RuntimeError("no horizon start kept: park() comes first")
        sc = self.scenario
        acc = IndexAccumulator(sc.W_e, sc.W_u, sc.Psi)
        prev = st.u
        for k in range(st.k, st.k + sc.horizon_samples):
            y_next, applied = y[k + 1].tolist(), u[k].tolist()
            acc.outside(y_next, *self.bounds)  # nothing where every output is inside
            acc.add(self.r[k + 1].tolist(), y_next,
                    [a - b for a, b in zip(applied, prev, strict=True)])
            prev = applied
        return value(score("the platform", acc, 0.0, 0.0, self.policy))
