"""The cloud's half of the competition loop (DESIGN.md, the seed's Fig. 1): every controller in
shadow, the selector, the handovers and the ledger. It never touches the plant: the site's half
(``cloudapc/site/loop.py``) reads and moves it, and reports each sample.

For each report of sample ``k`` (:meth:`CloudLoop.sample`): first what the site did over
``k - 1`` (its fallback, clamp and events, the outputs after it), scored and judged, and at a
horizon's end the selection, restarts, handover and the ledger's record of the horizon (one
transaction); then sample ``k``: new MV limits for every controller, the site's checked reading
into the shadow bank, every session ticked (the shadow observation; the real one, which the
active controller answers with the real move), the shadows advanced, and the move for the site.

The cloud keeps its own copy of the local PI: it competes in shadow like the vendors, and its real
law follows the site's (the same ticks, a handover where the site fell back), so that the oracle's
copy of it is the site's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from cloudapc.indices import IndexAccumulator
from cloudapc.ledger import RatingBook, RunRecorder, horizon_payments
from cloudapc.market import SandboxSession, Session, SessionError, TickResult
from cloudapc.model import output_bounds
from cloudapc.protocol import ConstraintsUpdate, Observation, PlantSpec
from cloudapc.records import CloudMove, Event, EventKind, HorizonRecord, OracleRecord, SiteReport
from cloudapc.runtime.oracle import Oracle
from cloudapc.runtime.records import RunResult
from cloudapc.runtime.sessions import scenario_spec, tick_budget
from cloudapc.runtime.shadows import ShadowBank
from cloudapc.scenarios import Scenario
from cloudapc.selector import Decision, Policy, RealRecord, Score, score, select
from cloudapc.site import LOCAL_PI_NAME, SafetyLayer
from cloudapc.wire import Mode, Tick


def policy_of(scenario: Scenario) -> Policy:
    """The selector's policy as the scenario sets it."""
    sel = scenario.selector
    return Policy(index=sel.index, price_weight=sel.price_weight, max_price=sel.max_price,
                  min_rating=sel.min_rating, currency=sel.currency)


class _Clock:
    """Per-controller call times, for the benchmark."""

    def __init__(self) -> None:
        self.ns: dict[str, dict[str, list[int]]] = {}

    def add(self, name: str, verb: str, ns: int) -> None:
        self.ns.setdefault(name, {}).setdefault(verb, []).append(ns)


class CloudLoop:
    """One run's cloud state, advanced a report at a time by :meth:`sample`."""

    def __init__(self, scenario: Scenario, sessions: Sequence[Session], initial: str,
                 compete: bool, recorder: RunRecorder | None, ratings: RatingBook | None,
                 spec: PlantSpec | None = None, start: int = 0, oracle: bool = True) -> None:
        """``start``: the first sample the site reports (a cloud that restarted takes a
        site's run up where the site is; the shadows start from the site's reading).
        ``oracle``: replay each horizon on the true plant where the site knows it and the
        scenario asks for it (not for a plant in real time: a replay takes seconds)."""
        self.started = time.perf_counter()
        self.start = start
        self.scenario = sc = scenario
        self.model = model = sc.model
        self.sessions = list(sessions)
        self.by_name = {s.name: s for s in sessions}
        if LOCAL_PI_NAME not in self.by_name:
            raise ValueError("the local PI must be among the sessions: it is the fallback")
        if initial not in self.by_name:
            raise ValueError(f"no session {initial!r} to start with")
        self.initial, self.compete, self.recorder = initial, compete, recorder
        self.local = self.by_name[LOCAL_PI_NAME]
        self.spec = scenario_spec(sc) if spec is None else spec
        self.N, self.Ne, self.dt = sc.n_samples, sc.horizon_samples, model.dt
        self.d = sc.disturbance_samples()
        self.r = sc.setpoint_samples()
        # the limits the shadows are clamped to: the site's, as the scenario sets them
        self.safety = SafetyLayer(model.u_min.tolist(), model.u_max.tolist(),
                                  model.du_max.tolist())
        self.policy = policy_of(sc)
        self.ratings = ratings if ratings is not None else RatingBook()
        self.infos = {s.name: s.info for s in sessions}
        self.horizon_hours = sc.horizon_samples * sc.sample_hours
        self.recorded = 0  # events already in the ledger
        self.bounds = output_bounds(model)
        self.output_names = {s.name for s in model.outputs}
        self.budget = tick_budget(sc)
        #: each horizon replayed on the true plant (docs/oracle.md): a simulation's only, made
        #: at the first report, which says whether the site knows the truth
        self.oracle: Oracle | None = None
        self.replays = oracle

        self.bank = ShadowBank(sc, [s.name for s in sessions] if compete else [])
        self.shadows = self.bank.names
        self.bank.resync_due = start > 0
        self.acc = {s.name: IndexAccumulator(sc.W_e, sc.W_u, sc.Psi) for s in sessions}
        self.clamps = dict.fromkeys(self.by_name, 0)
        self.excluded: set[str] = set()  # a verdict this horizon: no more ticks until restart
        self.retired: set[str] = set()   # out of restarts, or failed to restart: out for the run
        self.restarts = dict.fromkeys(self.by_name, 0)
        #: the controller in control judged on the real plant (selector/judge.py)
        self.real_record = RealRecord(sc.W_e, sc.Psi, self.bounds, trusted=LOCAL_PI_NAME)
        self.distrusted: dict[str, str] = {}  # flagged: why; eligible no more this run
        self.flagged_now: set[str] = set()   # flagged this horizon: not paid for it

        N = self.N
        self.Y = np.full((N + 1, model.n_y), np.nan)  # the true outputs (else the checked)
        self.U = np.full((N, model.n_u), np.nan)
        self.Y_site = np.full((N + 1, model.n_y), np.nan)
        self.active_log: list[str] = [""] * start  # "": a sample before this cloud's
        self.horizons: list[HorizonRecord] = []
        self.events: list[Event] = []
        self.clock = _Clock()

        self.current_limits: ConstraintsUpdate | None = None  # None: the spec's own limits
        self.u_applied = model.u_nominal.tolist()
        self.active = initial
        self.pending_handover = True
        self.last_switch: int | None = None  # the last handover or fallback, for the dwell
        self.link_down = False
        self.site_faulty: frozenset[str] = frozenset()  # as the site last said
        self.site_fallback = False  # the last fallback was for a site fault, not the vendor's
        self.paused = 0             # samples of this horizon the shadows were not scored
        self.pause = False          # the last sample's shadows were not scored
        self.obs: Observation | None = None  # the last sample's real observation
        self.unwritten: list[tuple[HorizonRecord, list[Event], list[Any], dict[str, float | None]]
                             ] = []  # horizons closed, for the ledger (settle)

    def event(self, k: int, kind: EventKind, controller: str, detail: str = "",
              verdict: str | None = None, active: bool = False) -> None:
        self.events.append(Event(k, k * self.dt, kind, controller, detail, verdict, active))

    def live(self, name: str) -> bool:
        return name not in self.excluded and name not in self.retired

    def fault(self, k: int, name: str, verdict: str, detail: str) -> None:
        """``name`` had a verdict at ``k``: counted against its horizon; a vendor is stopped
        and ticks no more until its restart."""
        self.acc[name].faults.append(f"{verdict}: {detail}")
        self.event(k, "fault", name, detail, verdict, active=name == self.active)
        if name != LOCAL_PI_NAME:
            self.by_name[name].stop()
            self.excluded.add(name)

    def resume_under_local_pi(self) -> None:
        """A run taken up mid-way (``start``): the site's local PI has the plant (it lost the
        link to the cloud before), and a controller alone gets it back at a horizon's end."""
        self.active, self.site_fallback, self.pending_handover = LOCAL_PI_NAME, True, True
        self.last_switch = self.start

    # -- one report -----------------------------------------------------------------------
    def sample(self, rep: SiteReport) -> CloudMove | None:
        """The site's report of sample ``k``: what it did over ``k - 1`` taken in, then the
        move for ``k`` (None after the last sample)."""
        k = rep.k
        if k == self.start:
            self.first(rep)
        elif rep.acted is not None:
            self.acted(rep)
        if k >= self.N:
            self.Y_site[k] = rep.y
            return None
        if self.oracle is not None and k % self.Ne == 0:  # before this sample's limits
            absent = {n: "stopped after a fault" if n in self.excluded else "retired"
                      for n in self.by_name if not self.live(n)}
            assert rep.truth_x is not None  # the site knows the truth: a simulation
            self.oracle.park(k, list(rep.truth_x), self.u_applied, self.active,
                             self.pending_handover, self.safety, self.sessions, absent)
        self.new_limits(k)
        self.read_site(rep)
        pause = self.link_down or (not self.scenario.disturbance_measured  # d estimated
                                   and bool(rep.faulty & self.output_names))
        if pause and self.shadows:
            self.paused += 1
        self.pause = pause
        self.obs = obs = Observation(
            k=k, t=k * self.dt, y=rep.y, r=tuple(self.r[k].tolist()), u_prev=rep.u_prev)
        answers = self.tick(k, obs, pause)
        for name, res in answers.items():
            if res.verdict is not None:
                self.fault(k, name, res.verdict, res.detail)
        self.advance_shadows(k, answers, pause)
        return self.move(k, answers.get(self.active))

    def checked(self, rep: SiteReport) -> list[float]:
        """The outputs a report says the plant had: a simulation's truth, else the checked
        readings (NaN where the site stood its estimate in: no figure counts an estimate)."""
        if rep.truth_y is not None:
            return list(rep.truth_y)
        return [math.nan if s.name in rep.faulty else v
                for s, v in zip(self.model.outputs, rep.y, strict=True)]

    def first(self, rep: SiteReport) -> None:
        """The run's first report: the outputs it starts from; the oracle where the site knows
        the truth (a simulation)."""
        sc = self.scenario
        self.Y[rep.k] = self.checked(rep)
        self.u_applied = list(rep.u_prev)
        if (self.compete and self.replays and sc.selector.oracle and rep.truth_x is not None
                and rep.k == 0):
            self.oracle = Oracle(sc, sc.true_plant, self.policy, self.budget, self.d, self.r)

    def acted(self, rep: SiteReport) -> None:
        """What the site did over the sample before ``rep``'s: its events, a fallback (the
        cloud's copy of the local PI takes over as the site's did), the clamp counted against
        the controller in control, the outputs after it; then that sample judged and, at a
        horizon's end, the horizon closed."""
        a = rep.acted
        assert a is not None
        k = a.k
        self.events.extend(a.events)
        for e in a.events:
            if e.kind == "fault" and e.controller == LOCAL_PI_NAME:
                self.acc[LOCAL_PI_NAME].faults.append(f"{e.verdict}: {e.detail}")
        kept = a.controller != self.active and a.fallback is None  # the site kept its own
        if kept:
            self.event(k, "handover-held", self.active,
                       f"the site kept {a.controller}: the move for sample {k} did not reach "
                       f"it in time")
        if a.fallback is not None:
            self.real_record.skip(LOCAL_PI_NAME)  # its loop took over another's: no measure
            self.site_fallback = a.fallback == "site"
            self.last_switch = k
        if (a.fallback is not None or kept) and a.controller == LOCAL_PI_NAME:
            assert self.obs is not None  # this copy follows the site's, which moved the plant
            self.local.submit(Tick(k=k, shadow=None, real=self.obs, mode="handover"),
                              self.budget)
            self.local.collect()
        self.active = a.controller
        if a.clamped:
            self.clamps[a.controller] += 1
        self.site_faulty = a.faulty
        self.u_applied = list(rep.u_prev)
        self.U[k] = rep.u_prev
        self.Y[k + 1] = self.checked(rep)
        self.active_log.append(a.controller)
        if not self.pause:
            self.judge_sample(k)
        if (k + 1) % self.Ne == 0:
            self.horizon_end(k)

    def new_limits(self, k: int) -> None:
        """New MV limits from ``k``: the site enforces them, every controller hears them."""
        limits = self.scenario.limits_from(k)
        if limits is None:
            return
        self.current_limits = limits
        self.safety.u_min, self.safety.u_max = list(limits.u_min), list(limits.u_max)
        self.safety.du_max = list(limits.du_max)
        self.event(k, "constraints", "site", limits.model_dump_json())
        for s in self.sessions:
            if self.live(s.name):
                fault = s.constraints(limits, self.budget)
                if fault is not None:
                    self.fault(k, s.name, "crash", fault)

    def read_site(self, rep: SiteReport) -> None:
        """The site's checked reading: its events, and into the shadow bank (resynced and
        the disturbance estimated from what the site trusts)."""
        k = rep.k
        self.events.extend(rep.events)
        self.link_down = rep.link_down
        self.site_faulty = rep.faulty
        self.Y_site[k] = rep.y
        self.bank.sense(k, rep.y, self.u_applied, bool(rep.faulty & self.output_names),
                        bool(rep.faulty) or rep.link_down, rep.d)

    def tick(self, k: int, obs: Observation, pause: bool) -> dict[str, TickResult]:
        """Every tick goes out before any answer is awaited; each is judged by its own budget,
        however long another one took. Nothing reaches the cloud while the link is down but
        the site's own loop, which the cloud's copy of the local PI follows."""
        live = [s for s in self.sessions if self.live(s.name)
                and not (self.link_down and s.name != LOCAL_PI_NAME)]
        sent: dict[str, int] = {}
        for s in live:
            name = s.name
            shadow = None
            if name in self.shadows and not pause:
                shadow = self.bank.observation(name, k, obs.t, obs.r)
            mode: Mode = ("observe" if name != self.active else
                          "handover" if self.pending_handover else "step")
            sent[name] = time.perf_counter_ns()
            s.submit(Tick(k=k, shadow=shadow, real=obs, mode=mode), self.budget)
        answers: dict[str, TickResult] = {}
        for s in live:
            answers[s.name] = res = s.collect()
            self.clock.add(s.name, "tick", time.perf_counter_ns() - sent[s.name])
            if res.cpu_ns is not None:  # what the kernel counted to its sandbox
                self.clock.add(s.name, "cpu", res.cpu_ns)
        self.pending_handover = False
        return answers

    def advance_shadows(self, k: int, answers: dict[str, TickResult], pause: bool) -> None:
        """Each controller's own loop on the selector's model (``shadows.py``)."""
        self.bank.advance(k, answers, pause, self.safety, self.acc, self.r[k + 1].tolist())

    def move(self, k: int, mine: TickResult | None) -> CloudMove:
        """The move for the site: the active vendor's, and why the site should take the plant
        from it (a fault, or its judgement on the real plant)."""
        active = self.active
        u = mine.u if mine is not None and mine.verdict is None else None
        why = None
        if active != LOCAL_PI_NAME:
            if u is None:
                why = f"after a fault of {active}"
            elif active in self.distrusted:
                why = f"{active} judged on the real plant: {self.distrusted[active]}"
        return CloudMove(k, active, None if u is None else tuple(u), why)

    def judge_sample(self, k: int) -> None:
        """Add sample ``k`` of the vendor in control to its real and predicted indices; past
        the site's hard threshold (``selector.real_ratio_hard``) it loses the plant at once."""
        name = self.active
        if name not in self.shadows:
            return
        self.real_record.add(name, self.r[k + 1], self.Y[k + 1], self.bank.Y[name][k + 1],
                             self.bank.Y[LOCAL_PI_NAME][k + 1])
        hard = self.scenario.selector.real_ratio_hard
        if hard is not None and name not in self.flagged_now and name != LOCAL_PI_NAME:
            j = self.real_record.judge(name, hard)
            if j.flagged:
                self.flag(k + 1, name, j.text(hard))

    def flag(self, k: int, name: str, why: str) -> None:
        """``name`` did far worse on the real plant than its shadow said: an incident while in
        control, unpaid for this horizon, and never eligible again this run."""
        self.event(k, "underperformed", name, why, active=True)
        self.flagged_now.add(name)
        self.distrusted.setdefault(name, why)

    # -- a horizon's end -------------------------------------------------------------------
    def horizon_end(self, k: int) -> None:
        """Score every controller, choose the next one, restart the excluded, hand over, and
        record the horizon (one ledger transaction) and the ratings."""
        Ne, h = self.Ne, (k + 1) // self.Ne - 1
        ratio = self.scenario.selector.real_ratio
        judged = tuple(self.real_record.judgements(ratio))
        for j in judged:
            if j.flagged and j.controller not in self.flagged_now:
                self.flag(k + 1, j.controller, j.text(ratio))
        scores, used = self.scores()
        if self.compete:
            decision = select(scores, self.active, LOCAL_PI_NAME, self.policy)
        else:  # alone: a controller the site took the plant from gets it back
            give_back = (self.site_fallback and self.active != self.initial
                         and self.initial not in self.retired)
            decision = Decision(winner=self.initial if give_back else self.active,
                                handover=give_back)
        ran = [a for a in self.active_log[h * Ne:(h + 1) * Ne] if a]  # who ran most of it
        record = HorizonRecord(index=h, start=h * self.scenario.horizon_h,
                               end=(h + 1) * self.scenario.horizon_h,
                               active=max(dict.fromkeys(ran), key=ran.count),
                               scores=scores, winner=decision.winner, judged=judged,
                               oracle=self.replay(k, decision.winner),
                               gains=self.bank.gains_now())
        self.horizons.append(record)
        for a in self.acc.values():
            a.reset()
        self.clamps = dict.fromkeys(self.by_name, 0)
        if k + 1 < self.N:
            self.restart_excluded(k + 1)
        self.excluded.clear()
        if self.paused:
            self.event(k + 1, "unscored", "site", f"{self.paused} samples of the horizon not "
                       f"scored (site fault or link loss)")
            self.paused = 0
        if decision.handover and decision.winner not in self.retired and k + 1 < self.N:
            self.hand_over(k + 1, decision.winner)
        self.bank.resync_due = self.scenario.selector.resync_shadows  # at the next reading
        paid = horizon_payments(ran, self.scenario.sample_hours, self.infos,
                                unpaid={LOCAL_PI_NAME, *self.flagged_now})
        self.flagged_now = set()
        self.real_record.reset()
        # the site's loop measures the mismatch only where it and its shadow started alike:
        # the first horizon, from the nominal state, before anyone else drove the plant
        self.real_record.skip(LOCAL_PI_NAME)
        new_events = self.events[self.recorded:]
        self.recorded = len(self.events)
        if self.recorder is not None:  # the whole horizon in one transaction, once the move
            self.unwritten.append((record, new_events, paid, used))  # is out (settle)
        self.ratings.add(record, new_events, [(p.vendor, p.currency, p.amount) for p in paid])

    def settle(self) -> None:
        """Write what the last report closed into the ledger, after the move for it has gone
        to the site: a horizon's one transaction takes longer than a sample's deadline
        allows in real time."""
        while self.unwritten and self.recorder is not None:
            self.recorder.horizon(*self.unwritten.pop(0))

    def replay(self, k: int, winner: str) -> OracleRecord | None:
        """The oracle's replay of the horizon ending at ``k``; a session whose copy broke its
        wire has lost its live controller too: a fault, restarted with the others."""
        if self.oracle is None:
            return None
        real = self.oracle.real_value(self.Y, self.U)
        record, lost = self.oracle.replay(self.sessions, self.score_of, winner, real)
        for name, why in lost.items():
            self.event(k + 1, "fault", name, f"its copy for the oracle: {why}", "crash",
                       active=name == self.active)
            self.excluded.add(name)
        return record

    def score_of(self, name: str, acc: IndexAccumulator) -> Score:
        """``name``'s score from ``acc``, held to its price and rating as admitted."""
        rating = None if name == LOCAL_PI_NAME else self.ratings.rating(name)
        info = self.infos[name]  # as admitted: a restart cannot reprice
        return score(name, acc, info.price, self.horizon_hours, self.policy, rating,
                     info.currency, distrusted=self.distrusted.get(name))

    def scores(self) -> tuple[dict[str, Score], dict[str, float | None]]:
        """Every scored controller's score over the horizon, and the rating each vendor was
        held to (None: the site's own)."""
        scores: dict[str, Score] = {}
        used: dict[str, float | None] = {}
        for s in self.sessions:
            a = self.acc[s.name]
            a.violations += self.clamps[s.name]
            if s.name in self.retired and not a.faults:
                a.faults.append("retired: out of restarts")
            if self.compete or s.name == self.active:
                used[s.name] = None if s.name == LOCAL_PI_NAME else self.ratings.rating(s.name)
                scores[s.name] = self.score_of(s.name, a)
        return scores, used

    def restart_excluded(self, k: int) -> None:
        """Restart every vendor excluded this horizon, retiring one out of restarts or whose
        restart fails (whatever a restart raises retires only that vendor)."""
        for name in sorted(self.excluded):
            if self.restarts[name] >= self.scenario.site.max_restarts:
                self.retired.add(name)
                self.event(k, "retired", name, f"{self.restarts[name]} restarts used")
                continue
            self.restarts[name] += 1
            session = self.by_name[name]
            try:
                session.start(self.spec)
                if name == self.active:  # a fresh controller takes the plant over bumplessly
                    self.pending_handover = True
                if self.current_limits is not None:  # the spec's limits no longer hold
                    fault = session.constraints(self.current_limits, self.budget)
                    if fault is not None:
                        raise SessionError(fault)
                self.event(k, "restart", name, f"restart {self.restarts[name]}")
            except Exception as exc:
                session.stop()
                self.retired.add(name)
                self.event(k, "retired", name, str(exc)[:500])

    def hand_over(self, k: int, winner: str) -> None:
        """The selector's winner takes the plant at ``k``, unless a site fault has not cleared
        or the minimum dwell since the last switch has not passed."""
        dt, dwell = self.dt, self.scenario.site.min_dwell_h
        held = None
        if self.site_faulty or self.link_down:
            held = (f"site fault not cleared: "
                    f"{', '.join(sorted(self.site_faulty)) or 'link to the cloud'}")
        elif self.last_switch is not None and (k - self.last_switch) * dt < dwell - 1e-9 * dt:
            held = (f"minimum dwell: {(k - self.last_switch) * dt:g} of {dwell:g} "
                    f"{self.model.time_unit} since the last switch")
        if held is not None:
            self.event(k, "handover-held", winner, held)
            return
        self.event(k, "handover", winner, f"from {self.active}")
        self.active = winner
        self.pending_handover = True
        self.last_switch = k

    def result(self) -> RunResult:
        self.settle()
        N = self.N
        return RunResult(
            scenario=self.scenario, controllers=[s.name for s in self.sessions],
            t=np.arange(N + 1) * self.dt, y=self.Y, r=self.r, u=self.U, d=self.d,
            active=self.active_log, shadow_y=self.bank.Y, shadow_u=self.bank.U,
            horizons=self.horizons, events=self.events, timings_ns=self.clock.ns,
            wall_s=time.perf_counter() - self.started,
            hosting={s.name: s.hosting for s in self.sessions},
            logs={s.name: list(s.log_paths) for s in self.sessions
                  if isinstance(s, SandboxSession)},
            y_site=self.Y_site, d_shadow=self.bank.D,
            gains=self.bank.G if self.bank.calibrated else None,
            gains_std=self.bank.G_std if self.bank.calibrated else None,
        )
