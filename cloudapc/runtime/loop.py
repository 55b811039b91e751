"""The competition loop, one sample at a time (DESIGN.md, the seed's Fig. 1).

Once per sample ``k``: the site reads the plant and checks every reading (docs/faults.md);
every session gets its shadow observation and answers a shadow move, which the selector clamps,
scores and integrates on its copy of the plant model; the active session gets the real
observation and answers the real move (the others observe it); the safety layer clamps the real
move, and any fault hands the plant to the local PI within the same sample. At each horizon's
end the selector ranks the eligible controllers and the winner takes over bumplessly, and the
ledger records the horizon (scores, events, payments) in one transaction.

:class:`Loop` holds a run's state; each step of a sample is one of its methods, in the order
:meth:`Loop.sample` calls them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from cloudapc.ledger import RatingBook, RunRecorder, horizon_payments
from cloudapc.market import SandboxSession, Session, SessionError, TickResult
from cloudapc.protocol import ConstraintsUpdate, Observation, PlantSpec
from cloudapc.records import Event, EventKind, HorizonRecord, OracleRecord
from cloudapc.runtime.oracle import Oracle
from cloudapc.runtime.records import RunResult
from cloudapc.runtime.sessions import scenario_spec, tick_budget
from cloudapc.runtime.shadows import ShadowBank
from cloudapc.scenarios import Scenario
from cloudapc.selector import (
    Decision,
    IndexAccumulator,
    Policy,
    RealRecord,
    Score,
    output_bounds,
    score,
    select,
)
from cloudapc.site import (
    LOCAL_PI_NAME,
    FaultInjector,
    PlantGateway,
    SafetyLayer,
    SiteMonitor,
    simulated,
)
from cloudapc.site.monitor import Reading
from cloudapc.wire import Mode, Tick

Progress = Callable[[int], None]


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


def run(
    scenario: Scenario,
    sessions: Sequence[Session],
    initial: str = LOCAL_PI_NAME,
    compete: bool = True,
    progress: Progress | None = None,
    recorder: RunRecorder | None = None,
    ratings: RatingBook | None = None,
    spec: PlantSpec | None = None,
    plant: PlantGateway | None = None,
) -> RunResult:
    """Run ``scenario`` on its simulated plant with started ``sessions``.

    ``compete``: run every session in shadow and hand the plant over at each horizon's end; if
    False only ``initial`` controls (the local PI standing by as fallback), the seed's
    "controller alone". A session with a verdict is excluded for the rest of the horizon and
    restarted before the next one, at most ``site.max_restarts`` times a run.
    ``recorder``: the ledger, written at each horizon's end. ``ratings``: the vendors' ratings
    so far (neutral without), held against the site's ``min_rating`` and updated as each
    horizon ends. ``spec``: what the sessions were started with, and a restarted one is again
    (default the scenario's nominal spec). ``plant``: the plant to run on (default the
    scenario's, simulated here with its faults; ``site/gateway.py``).
    """
    loop = Loop(scenario, sessions, initial, compete, recorder, ratings, spec, plant)
    for k in range(scenario.n_samples):
        loop.sample(k)
        if progress is not None:
            progress(k + 1)
    return loop.result()


class Loop:
    """One run's state, advanced a sample at a time by :meth:`sample`."""

    def __init__(self, scenario: Scenario, sessions: Sequence[Session], initial: str,
                 compete: bool, recorder: RunRecorder | None, ratings: RatingBook | None,
                 spec: PlantSpec | None = None, plant: PlantGateway | None = None) -> None:
        self.started = time.perf_counter()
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
        true_plant = sc.true_plant
        self.N, self.Ne, self.dt = sc.n_samples, sc.horizon_samples, model.dt
        self.d = sc.disturbance_samples()
        self.r = sc.setpoint_samples()
        self.plant = plant if plant is not None else simulated(
            model, true_plant, self.d, sc.disturbance_measured, sc.faults)
        self.link = FaultInjector(model, sc.faults)  # the simulated link's faults (link-loss)
        self.monitor = SiteMonitor(model, sc.site.sensor_tolerance, sc.site.clear_samples)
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
        #: each horizon replayed on the true plant (docs/oracle.md); a simulation's only
        truth = self.plant.truth()
        if truth is None:  # the run's figures are of the true outputs
            raise ValueError("the competition loop runs on a simulated plant, whose truth it "
                             "scores; a real plant's site comes with the site process")
        self.oracle = (Oracle(sc, true_plant, self.policy, self.budget, self.d, self.r)
                       if compete and sc.selector.oracle else None)

        self.bank = ShadowBank(sc, [s.name for s in sessions] if compete else [])
        self.shadows = self.bank.names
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
        self.Y = np.empty((N + 1, model.n_y))
        self.U = np.empty((N, model.n_u))
        self.Y[0] = truth.y
        self.Y_site = np.empty((N + 1, model.n_y))
        self.active_log: list[str] = []
        self.horizons: list[HorizonRecord] = []
        self.events: list[Event] = []
        self.clock = _Clock()

        self.current_limits: ConstraintsUpdate | None = None  # None: the spec's own limits
        self.u_applied = model.u_nominal.tolist()
        self.active = initial
        self.pending_handover = True
        self.last_switch: int | None = None  # the last handover or fallback, for the dwell
        self.link_was_down = False
        self.link_down = False
        self.site_fallback = False  # the last fallback was for a site fault, not the vendor's
        self.paused = 0             # samples of this horizon the shadows were not scored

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

    # -- one sample ------------------------------------------------------------------------
    def sample(self, k: int) -> None:
        if self.oracle is not None and k % self.Ne == 0:  # before this sample's limits
            absent = {n: "stopped after a fault" if n in self.excluded else "retired"
                      for n in self.by_name if not self.live(n)}
            truth = self.plant.truth()
            assert truth is not None  # an oracle runs only on a simulated plant
            self.oracle.park(k, truth.x, self.u_applied, self.active,
                             self.pending_handover, self.safety, self.sessions, absent)
        self.new_limits(k)
        seen = self.read_site(k)
        pause = self.link_down or (not self.scenario.disturbance_measured  # d estimated
                                   and bool(seen.faulty & self.output_names))
        if pause and self.shadows:
            self.paused += 1
        obs = Observation.model_construct(k=k, t=k * self.dt, y=tuple(seen.y),
                                          r=tuple(self.r[k].tolist()),
                                          u_prev=tuple(self.u_applied))
        answers = self.tick(k, obs, pause)
        for name, res in answers.items():
            if res.verdict is not None:
                self.fault(k, name, res.verdict, res.detail)
        self.advance_shadows(k, answers, pause)
        self.move_plant(k, obs, seen, answers.get(self.active))
        if not pause:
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

    def read_site(self, k: int) -> Reading:
        """The site checks every measurement before anyone sees it; the shadows are resynced
        and the disturbance estimated from what it trusts."""
        sensed = self.plant.sense(k)
        z = sensed.y
        mon = self.monitor
        seen = mon.first(z) if k == 0 else mon.sensors(z, self.u_applied, self.bank.d)
        for f in seen.found:
            self.event(k, "site-fault", "site", f.text())
        for name in seen.cleared:
            self.event(k, "fault-cleared", "site", f"{name}: readings pass every check again")
        self.link_down = self.link.link_down(k)
        if self.link_down != self.link_was_down:
            self.event(k, "site-fault" if self.link_down else "fault-cleared", "site",
                       "link to the cloud lost: no answer within the sample (watchdog)"
                       if self.link_down else "link to the cloud back")
            self.link_was_down = self.link_down
        y = seen.y
        self.Y_site[k] = y
        sensor_fault = bool(seen.faulty & self.output_names)
        self.bank.sense(k, y, self.u_applied, sensor_fault, bool(seen.faulty) or self.link_down,
                        sensed.d if self.scenario.disturbance_measured else None)
        return seen

    def tick(self, k: int, obs: Observation, pause: bool) -> dict[str, TickResult]:
        """Every tick goes out before any answer is awaited; each is judged by its own budget,
        however long another one took. Nothing reaches the cloud while the link is down."""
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
            s.submit(Tick.model_construct(k=k, shadow=shadow, real=obs, mode=mode), self.budget)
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

    def move_plant(self, k: int, obs: Observation, seen: Reading, mine: TickResult | None
                   ) -> None:
        """The real move: the active controller's, else the local PI's after a fallback in this
        sample; clamped by the safety layer and applied by the (simulated) actuators."""
        real = mine.u if mine is not None and mine.verdict is None else None
        active = self.active
        why, site = None, False
        if active != LOCAL_PI_NAME:
            if seen.faulty:
                why = f"site fault on {', '.join(sorted(seen.faulty))}"
                site = real is not None or self.link_down
            elif self.link_down:
                why, site = f"watchdog: no move from {active} (link to the cloud lost)", True
            elif real is None:
                why = f"after a fault of {active}"
            elif active in self.distrusted:
                why = f"{active} judged on the real plant: {self.distrusted[active]}"
        if why is not None:
            real = self.fall_back(k, obs, why, site)
        if real is None:  # the local PI itself failed: hold the input, the safest move there is
            real = self.u_applied
        applied, clamped = self.safety.clamp(real, self.u_applied)
        if clamped:
            self.clamps[self.active] += 1
            self.event(k, "clamp", self.active, f"{real} -> {applied}", active=True)
        moved = self.plant.act(k, applied)  # where the actuators really went
        act = self.monitor.actuators(applied, moved)
        for f in act.found:
            self.event(k, "site-fault", "site", f.text())
        for name in act.cleared:
            self.event(k, "fault-cleared", "site", f"{name}: follows its command again")
        self.u_applied = moved
        self.U[k] = moved
        after = self.plant.truth()
        assert after is not None  # checked at the start: a simulated plant
        self.Y[k + 1] = y = after.y
        if not all(lo <= v <= hi for v, lo, hi in zip(y, *self.bounds, strict=True)):
            # the real plant outside a hard bound under it: an incident, not an exclusion
            self.event(k + 1, "output-bound", self.active, f"y = {list(y)}", active=True)
        self.active_log.append(self.active)

    def fall_back(self, k: int, obs: Observation, why: str, site: bool) -> list[float] | None:
        """The plant goes to the local PI within this sample; its move (None if it failed).
        ``site``: for a site fault, not the vendor's own."""
        self.event(k, "fallback", LOCAL_PI_NAME, why, active=True)
        self.real_record.skip(LOCAL_PI_NAME)  # its loop took over another's: no measure
        self.site_fallback = site
        self.active = LOCAL_PI_NAME
        self.last_switch = k
        self.local.submit(Tick(k=k, shadow=None, real=obs, mode="handover"), self.budget)
        back = self.local.collect()
        if back.verdict is not None:
            self.acc[LOCAL_PI_NAME].faults.append(f"{back.verdict}: {back.detail}")
            self.event(k, "fault", LOCAL_PI_NAME, back.detail, back.verdict, active=True)
        return back.u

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
        ran = self.active_log[h * Ne:(h + 1) * Ne]  # the controller that ran most of it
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
        if self.recorder is not None:  # the whole horizon in one transaction, as it ends
            self.recorder.horizon(record, new_events, paid, used)
        self.ratings.add(record, new_events, [(p.vendor, p.currency, p.amount) for p in paid])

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
        if self.monitor.faulty or self.link_down:
            held = (f"site fault not cleared: "
                    f"{', '.join(sorted(self.monitor.faulty)) or 'link to the cloud'}")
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
        N = self.N
        self.Y_site[N] = self.monitor.sensors(self.plant.sense(N).y, self.u_applied,
                                              self.bank.d).y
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
