"""Predictive selection (seed, end of "Controller Performance Measurement"): every controller
simulated by the selector in advance, in closed loop on its nominal plant model, on a
predetermined reference ``r`` and disturbance ``d``; ranked by the selector's index over the
whole trace, so that the best controller can be selected before the plant needs it.

Each controller runs the loop the selector runs for it in a competition, its shadow loop (the
``shadow_step`` verb), side by side with the others and through the same hosting and admission
as ``compete``. There is no real plant: the ``real`` observation of every tick is the
controller's own simulated one, which it only observes. Nothing is recorded in the ledger as a
run; ratings are read from it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from cloudapc.indices import IndexAccumulator
from cloudapc.ledger import Ledger, RatingBook
from cloudapc.market import Session
from cloudapc.market.signing import Verdict
from cloudapc.predict.trace import PredictionPlan
from cloudapc.runtime.admission import admit_controllers, hosting_for
from cloudapc.runtime.arbiter import Scorer, policy_of
from cloudapc.runtime.pool import ControllerPool
from cloudapc.runtime.recorder import EventLog
from cloudapc.runtime.sessions import (
    Hosting,
    close_sessions,
    open_session_groups,
    scenario_spec,
    tick_budget,
)
from cloudapc.runtime.shadows import ShadowBank
from cloudapc.scenarios import Scenario
from cloudapc.selector import Score, select
from cloudapc.site import LOCAL_PI_NAME, SafetyLayer
from cloudapc.wire import Tick

Progress = Callable[[int], None]

#: ``select`` is asked with no controller holding the plant: a prediction has no incumbent
NO_INCUMBENT = ""


@dataclass(frozen=True, slots=True)
class PredictedHorizon:
    """One evaluation horizon of the trace: every controller's score and the best eligible."""

    index: int
    start: float
    end: float
    scores: dict[str, Score]
    winner: str


@dataclass(frozen=True, slots=True)
class Ranked:
    """One controller's place: its whole-trace score (``score.total`` is what is ranked)."""

    rank: int
    controller: str
    score: Score
    price: float
    currency: str
    rating: float | None  # None: the site's own controller, never held to a minimum
    horizons_won: int
    hosting: str


@dataclass
class Prediction:
    """A finished prediction. Arrays per controller: ``y (N+1, n_y)``, ``u (N, n_u)``; the
    trace ``t (N+1,)``, ``r (N+1, n_y)``, ``d (N, n_d)``."""

    plan: PredictionPlan
    ranking: list[Ranked]
    horizons: list[PredictedHorizon]
    selected: str
    t: np.ndarray
    r: np.ndarray
    d: np.ndarray
    y: dict[str, np.ndarray]
    u: dict[str, np.ndarray]
    #: the first fault of each controller that had one: ``(t, "verdict: detail")``
    faults: dict[str, tuple[float, str]] = field(default_factory=dict)
    signatures: dict[str, Verdict] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)
    conformance: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def scenario(self) -> Scenario:
        return self.plan.scenario

    def entry(self, controller: str) -> Ranked:
        return next(r for r in self.ranking if r.controller == controller)


def _add(total: IndexAccumulator, part: IndexAccumulator) -> None:
    total.error += part.error
    total.moves += part.moves
    total.excursion += part.excursion
    total.violations += part.violations
    total.faults.extend(part.faults)


def _rank_key(s: Score) -> tuple[bool, bool, int, float]:
    """The eligible first, then the least violating, then the barred (docs/selection.md)."""
    return (not s.eligible, s.barred or not s.violations, s.violations,
            s.total if math.isfinite(s.total) else math.inf)


def simulate(plan: PredictionPlan, sessions: Sequence[Session],
             ratings: RatingBook | None = None, progress: Progress | None = None) -> Prediction:
    """Run the prediction with started ``sessions`` (the local PI among them) and rank them.

    A controller that faults (a verdict: timeout, crash, protocol, non-finite, shape) gets no
    more ticks, its input is held for the rest of the trace and it is not eligible; a clamped
    move is a violation and an output outside a hard bound an excursion in the index, as in a
    competition's shadow loop (docs/selection.md).
    ``ratings``: held against the policy's ``min_rating`` (neutral without); a prediction never
    changes them.
    """
    started = time.perf_counter()
    sc = plan.scenario
    model = sc.model
    N, Ne, dt = sc.n_samples, sc.horizon_samples, model.dt
    # the competition's parts: a prediction's controllers are never restarted
    pool = ControllerPool(sessions, scenario_spec(sc), tick_budget(sc), 0, EventLog(dt))
    names = pool.names
    ratings = ratings if ratings is not None else RatingBook()
    rating = {n: None if n == LOCAL_PI_NAME else ratings.rating(n) for n in names}
    scorer = Scorer(policy_of(sc), {s.name: s.info for s in sessions},
                    Ne * sc.sample_hours, rating.__getitem__)
    bank = ShadowBank(sc, names)  # every controller's loop on the nominal model
    d, r = sc.disturbance_samples(), sc.setpoint_samples()
    safety = SafetyLayer(model.u_min.tolist(), model.u_max.tolist(), model.du_max.tolist())
    acc = {n: IndexAccumulator(sc.W_e, sc.W_u, sc.Psi) for n in names}
    whole = {n: IndexAccumulator(sc.W_e, sc.W_u, sc.Psi) for n in names}
    faults: dict[str, tuple[float, str]] = {}
    horizons: list[PredictedHorizon] = []
    for k in range(N):
        t, r_k = k * dt, tuple(r[k].tolist())
        ticks = {}
        for n in names:
            if n not in faults:  # its own simulated observation is its real one: it observes
                obs = bank.observation(n, k, t, r_k)
                ticks[n] = Tick.model_construct(k=k, shadow=obs, real=obs, mode="observe")
        answers = pool.tick(ticks)
        for n, res in answers.items():
            if res.verdict is not None:
                acc[n].faults.append(f"{res.verdict}: {res.detail}")
                faults[n] = (t, f"{res.verdict}: {res.detail}")
                pool.exclude(n)  # out for the trace (the local PI too): its input is held
        bank.advance(k, answers, False, safety, acc, r[k + 1].tolist(), d[k].tolist())
        if (k + 1) % Ne == 0:
            horizons.append(_horizon(plan, (k + 1) // Ne - 1, scorer, acc, whole, faults))
        if progress is not None:
            progress(k + 1)
    return _ranked(plan, pool, scorer, whole, horizons, faults, bank, started)


def _horizon(plan: PredictionPlan, h: int, scorer: Scorer, acc: dict[str, IndexAccumulator],
             whole: dict[str, IndexAccumulator], faults: dict[str, tuple[float, str]]
             ) -> PredictedHorizon:
    """Horizon ``h`` scored, its best eligible chosen, its sums added to the whole trace's."""
    scores = {}
    for n, a in acc.items():
        if n in faults and not a.faults:
            a.faults.append(f"out since its fault at t = {faults[n][0]:.3f}")
        scores[n] = scorer(n, a)
        _add(whole[n], a)
        a.reset()
    winner = select(scores, NO_INCUMBENT, LOCAL_PI_NAME, scorer.policy).winner
    hz = plan.scenario.horizon_h
    return PredictedHorizon(index=h, start=h * hz, end=(h + 1) * hz, scores=scores,
                            winner=winner)


def _ranked(plan: PredictionPlan, pool: ControllerPool, scorer: Scorer,
            whole: dict[str, IndexAccumulator], horizons: list[PredictedHorizon],
            faults: dict[str, tuple[float, str]], bank: ShadowBank, started: float
            ) -> Prediction:
    """The whole trace's ranking (stable: the local PI first among equals)."""
    sc, names = plan.scenario, pool.names
    trace_hours = sc.n_samples * sc.sample_hours
    totals = {n: scorer(n, whole[n], hours=trace_hours) for n in names}
    won = {n: sum(h.winner == n for h in horizons) for n in names}
    order = sorted(names, key=lambda n: _rank_key(totals[n]))
    infos = scorer.infos
    ranking = [Ranked(rank=i + 1, controller=n, score=totals[n], price=infos[n].price,
                      currency=infos[n].currency, rating=scorer.rating(n),
                      horizons_won=won[n], hosting=pool.by_name[n].hosting)
               for i, n in enumerate(order)]
    selected = select(totals, NO_INCUMBENT, LOCAL_PI_NAME, scorer.policy).winner
    return Prediction(plan=plan, ranking=ranking, horizons=horizons, selected=selected,
                      t=np.arange(sc.n_samples + 1) * sc.model.dt, r=sc.setpoint_samples(),
                      d=sc.disturbance_samples(), y=bank.Y, u=bank.U, faults=faults,
                      wall_s=time.perf_counter() - started)


def predict(
    plan: PredictionPlan,
    names: Sequence[str] | None = None,
    hosting: Hosting | None = None,
    ledger: Ledger | None = None,
    conformance: bool = False,
    progress: Progress | None = None,
    announce: Callable[[list[str]], None] | None = None,
) -> Prediction:
    """Admit the named controllers (all installed by default) as ``compete`` does, run them
    side by side on ``plan`` and rank them. ``ledger``: the ratings' history (neutral without)
    and, with ``conformance``, where admission outcomes are looked up and recorded (as
    ``compete`` records them); the prediction itself is never recorded."""
    scenario = plan.scenario
    hosting = hosting_for(scenario, hosting)
    a = admit_controllers(scenario, names, hosting, ledger, conformance, announce)
    chosen, signatures, refused, checked = a.chosen, a.signatures, a.refused, a.checked
    ratings = RatingBook(ledger.histories()) if ledger is not None else RatingBook()
    failed: dict[str, str] = {}
    [sessions] = open_session_groups([chosen], scenario_spec(scenario), hosting, failed,
                                     a.plugins)
    for name, why in failed.items():  # a plugin that cannot start is not run at all
        refused[name] = f"failed to start: {why}"
    try:
        result = simulate(plan, sessions, ratings, progress)
    finally:
        close_sessions(sessions)
    result.signatures, result.refused, result.conformance = signatures, refused, checked
    return result
