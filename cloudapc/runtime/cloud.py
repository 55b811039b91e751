"""The cloud's half of the competition loop (DESIGN.md, the seed's Fig. 1): every controller in
shadow, the selector, the handovers and the ledger. It never touches the plant: the site's half
(``cloudapc/site/loop.py``) reads and moves it, and reports each sample.

:class:`CloudLoop` composes the parts, each of which owns its state: the controllers
(``pool.py``), their shadow copies on the selector's model (``shadows.py``), who controls and
why (``arbiter.py``), the record of the run and the ledger (``recorder.py``), and the oracle
(``oracle.py``). For each report of sample ``k`` (:meth:`CloudLoop.sample`): first what the site
did over ``k - 1``, judged, and at a horizon's end the horizon closed; then sample ``k``: new MV
limits, the site's checked reading into the shadow bank, every controller ticked, the shadows
advanced, and the move for the site.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from cloudapc.ledger import RatingBook, RunRecorder
from cloudapc.market import SandboxSession, Session, TickResult
from cloudapc.protocol import Observation, PlantSpec
from cloudapc.records import CloudMove, OracleRecord, SiteReport
from cloudapc.runtime.arbiter import Arbiter
from cloudapc.runtime.oracle import Oracle
from cloudapc.runtime.pool import ControllerPool
from cloudapc.runtime.recorder import EventLog, Recorder
from cloudapc.runtime.records import RunResult
from cloudapc.runtime.sessions import scenario_spec, tick_budget
from cloudapc.runtime.shadows import ShadowBank
from cloudapc.runtime.siteview import SiteView
from cloudapc.scenarios import Scenario
from cloudapc.site import LOCAL_PI_NAME, SafetyLayer
from cloudapc.site.pace import PACE
from cloudapc.wire import Mode, Tick


class CloudLoop:
    """One run's cloud state, advanced a report at a time by :meth:`sample`."""

    def __init__(self, scenario: Scenario, sessions: Sequence[Session], initial: str,
                 compete: bool, recorder: RunRecorder | None, ratings: RatingBook | None,
                 spec: PlantSpec | None = None, start: int = 0, oracle: bool = True) -> None:
        """``start``: the first sample the site reports (a cloud that restarted takes a
        site's run up where the site is; the shadows start from the site's reading).
        ``oracle``: replay each horizon on the true plant where the site knows it and the
        scenario asks for it (not for a plant in real time: a replay takes seconds)."""
        self.started, self.start = time.perf_counter(), start
        self.scenario = sc = scenario
        self.model = model = sc.model
        self.N, self.dt = sc.n_samples, model.dt
        self.r = sc.setpoint_samples()
        log = EventLog(model.dt)
        self.pool = ControllerPool(sessions, scenario_spec(sc) if spec is None else spec,
                                   tick_budget(sc), sc.site.max_restarts, log)
        if initial not in self.pool.by_name:
            raise ValueError(f"no session {initial!r} to start with")
        self.recorder = Recorder(log, recorder, ratings)
        self.arbiter = Arbiter(sc, self.pool.names, {s.name: s.info for s in sessions},
                               initial, compete, self.recorder)
        # the limits the shadows are clamped to: a copy of the site's, which enforces them
        self.safety = SafetyLayer(model.u_min.tolist(), model.u_max.tolist(),
                                  model.du_max.tolist())
        self.bank = ShadowBank(sc, self.pool.names if compete else [])
        self.bank.resync_due = start > 0
        self.site = SiteView(sc, start)
        #: each horizon replayed on the true plant (docs/oracle.md): a simulation's only (the
        #: first report says whether the site knows the truth)
        self.oracle = (Oracle(sc, sc.true_plant, self.arbiter.policy, self.pool.budget,
                              sc.disturbance_samples(), self.r)
                       if oracle and compete and sc.selector.oracle and start == 0 else None)

    @property
    def active(self) -> str:
        return self.arbiter.active

    def knows(self, name: str) -> bool:
        return name in self.pool.by_name

    def fault(self, k: int, name: str, verdict: str, detail: str) -> None:
        self.arbiter.fault(k, name, verdict, detail)
        self.pool.exclude(name)

    # -- one report -----------------------------------------------------------------------
    def sample(self, rep: SiteReport) -> CloudMove | None:
        """The site's report of sample ``k``: what it did over ``k - 1`` taken in, then the
        move for ``k`` (None after the last sample)."""
        k, site = rep.k, self.site
        if k == self.start:
            site.first(rep)
            if rep.truth_x is None:  # the site does not know the truth: a real plant
                self.oracle = None
        elif rep.acted is not None:
            self.acted(rep)
        if k >= self.N:
            site.Y_site[k] = rep.y
            return None
        if self.oracle is not None and k % self.scenario.horizon_samples == 0:
            assert rep.truth_x is not None  # before this sample's limits
            self.oracle.park(k, list(rep.truth_x), site.u_applied, self.active,
                             self.arbiter.handing_over, self.safety, self.pool.sessions,
                             self.pool.absent())
        limits = self.scenario.limits_from(k)
        if limits is not None:  # the site enforces them, every controller hears them
            self.safety.set_limits(limits)
            self.recorder.log.add(k, "constraints", "site", limits.model_dump_json())
            for name, why in self.pool.constraints(limits).items():
                self.fault(k, name, "crash", why)
        self.read_site(rep)
        site.obs = obs = Observation(
            k=k, t=k * self.dt, y=rep.y, r=tuple(self.r[k].tolist()), u_prev=rep.u_prev)
        answers = self.tick(k, obs)
        for name, res in answers.items():
            if res.verdict is not None:
                self.fault(k, name, res.verdict, res.detail)
        self.bank.advance(k, answers, site.pause, self.safety, self.arbiter.acc,
                          self.r[k + 1].tolist())
        mine = answers.get(self.active)
        u = mine.u if mine is not None and mine.verdict is None else None
        return CloudMove(k, self.active, None if u is None else tuple(u),
                         self.arbiter.why_not(u))

    def acted(self, rep: SiteReport) -> None:
        """What the site did over the sample before ``rep``'s: its events, a fallback or the
        local PI's restart after a hold (the cloud's copy of it takes over as the site's did),
        the clamp counted against the controller in control, the outputs after it; then that
        sample judged and, at a horizon's end, the horizon closed."""
        a, site, arb = rep.acted, self.site, self.arbiter
        assert a is not None
        k = a.k
        self.recorder.log.extend(a.events)
        for e in a.events:
            if e.kind == "fault" and e.controller == LOCAL_PI_NAME:
                arb.acc[LOCAL_PI_NAME].faults.append(f"{e.verdict}: {e.detail}")
        kept = a.controller != self.active and a.fallback is None  # the site kept its own
        if kept:
            self.recorder.log.add(k, "handover-held", self.active, f"the site kept "
                                  f"{a.controller}: the move for sample {k} did not reach it "
                                  f"in time")
        if (a.fallback is not None or kept or a.resumed) and a.controller == LOCAL_PI_NAME:
            assert site.obs is not None
            self.pool.follow_site(k, site.obs)
        arb.site_took(k, a.controller, a.fallback)
        if a.clamped:
            arb.clamps[a.controller] += 1
        site.acted(rep)
        if not site.pause and self.active in self.bank.names:
            y = self.bank.Y
            arb.judge_sample(k, self.r[k + 1], site.Y[k + 1], y[self.active][k + 1],
                             y[LOCAL_PI_NAME][k + 1])
        if (k + 1) % self.scenario.horizon_samples == 0:
            self.horizon_end(k)

    def read_site(self, rep: SiteReport) -> None:
        """The site's checked reading: its events, and into the shadow bank (resynced and
        the disturbance estimated from what the site trusts)."""
        self.recorder.log.extend(rep.events)
        sensor_fault = self.site.read(rep, scored=bool(self.bank.names))
        self.bank.sense(rep.k, rep.y, self.site.u_applied, sensor_fault,
                        bool(rep.faulty - {PACE}) or rep.link_down, rep.d)  # as the site

    def tick(self, k: int, obs: Observation) -> dict[str, TickResult]:
        """Every live controller's tick: its shadow observation and the real one, which the one
        in control answers with the real move. Nothing reaches the cloud while the link is down
        but the site's own loop, which the cloud's copy of the local PI follows."""
        pool, arb, site = self.pool, self.arbiter, self.site
        ticks = {}
        for name in pool.names:
            if not pool.live(name) or (site.link_down and name != LOCAL_PI_NAME):
                continue
            shadow = None
            if name in self.bank.names and not site.pause:
                shadow = self.bank.observation(name, k, obs.t, obs.r)
            mode: Mode = ("observe" if name != arb.active else
                          "handover" if arb.handing_over else "step")
            ticks[name] = Tick(k=k, shadow=shadow, real=obs, mode=mode)
        answers = pool.tick(ticks)
        arb.handing_over = False
        return answers

    # -- a horizon's end -------------------------------------------------------------------
    def horizon_end(self, k: int) -> None:
        """Score every controller, choose the next one, restart the excluded, hand over, and
        record the horizon (one ledger transaction) and the ratings."""
        Ne, pool, arb, site = self.scenario.horizon_samples, self.pool, self.arbiter, self.site
        h = (k + 1) // Ne - 1
        ran = [a for a in site.active[h * Ne:(h + 1) * Ne] if a]  # who ran most of it
        record, decision, used = arb.close_horizon(k, ran, pool.retired,
                                                   lambda winner: self.replay(k, winner),
                                                   self.bank.gains_now())
        going_on = k + 1 < self.N
        if self.active in pool.restart_excluded(k + 1, restart=going_on):
            arb.handing_over = True  # a fresh controller takes the plant over bumplessly
        if site.paused:
            self.recorder.log.add(k + 1, "unscored", "site", f"{site.paused} samples of the "
                                  f"horizon not scored (site fault or link loss)")
            site.paused = 0
        if decision.handover and decision.winner not in pool.retired and going_on:
            arb.hand_over(k + 1, decision.winner, site.fault())
        self.bank.resync_due = self.scenario.selector.resync_shadows  # at the next reading
        self.recorder.horizon(record, arb.payments(ran), used)

    def replay(self, k: int, winner: str) -> OracleRecord | None:
        """The oracle's replay of the horizon ending at ``k``; a session whose copy broke its
        wire has lost its live controller too: a fault, restarted with the others."""
        if self.oracle is None:
            return None
        real = self.oracle.real_value(self.site.Y, self.site.U)
        record, lost = self.oracle.replay(self.pool.sessions, self.arbiter.score_of, winner,
                                          real)
        for name, why in lost.items():
            self.recorder.log.add(k + 1, "fault", name, f"its copy for the oracle: {why}",
                                  "crash", active=name == self.active)
            self.pool.exclude(name, stop=False)
        return record

    def settle(self) -> None:
        """The ledger's record of what the last report closed (``Recorder.settle``)."""
        self.recorder.settle()

    def result(self) -> RunResult:
        self.recorder.settle()
        sc, site, bank, sessions = self.scenario, self.site, self.bank, self.pool.sessions
        return RunResult(
            scenario=sc, controllers=self.pool.names,
            t=np.arange(self.N + 1) * self.dt, y=site.Y, r=self.r, u=site.U,
            d=sc.disturbance_samples(), active=site.active, shadow_y=bank.Y, shadow_u=bank.U,
            horizons=self.recorder.horizons, events=self.recorder.log.events,
            timings_ns=self.pool.times.ns, wall_s=time.perf_counter() - self.started,
            hosting={s.name: s.hosting for s in sessions},
            logs={s.name: list(s.log_paths) for s in sessions if isinstance(s, SandboxSession)},
            y_site=site.Y_site, d_shadow=bank.D,
            gains=bank.G if bank.calibrated else None,
            gains_std=bank.G_std if bank.calibrated else None,
        )
