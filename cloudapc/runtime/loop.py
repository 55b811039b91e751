"""The competition loop, one sample at a time (DESIGN.md, the seed's Fig. 1).

Once per sample ``k``: the site reads the plant and checks every reading (docs/faults.md);
every session gets its shadow observation and answers a shadow move, which the selector clamps,
scores and integrates on its copy of the plant model; the active session gets the real
observation and answers the real move (the others observe it); the safety layer clamps the real
move, and any fault hands the plant to the local PI within the same sample. At each horizon's
end the selector ranks the eligible controllers and the winner takes over bumplessly, and the
ledger records the horizon (scores, events, payments) in one transaction.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from cloudapc.ledger import RatingBook, RunRecorder, horizon_payments
from cloudapc.market import SandboxSession, Session, SessionError, TickResult
from cloudapc.protocol import ConstraintsUpdate, Observation
from cloudapc.runtime.sessions import scenario_spec, tick_budget
from cloudapc.scenarios import Scenario
from cloudapc.selector import (
    Decision,
    DisturbanceObserver,
    IndexAccumulator,
    Policy,
    Score,
    output_bounds,
    score,
    select,
    shadow_move,
    shadow_observation,
    sse_per_output,
)
from cloudapc.site import (
    LOCAL_PI_NAME,
    FaultInjector,
    SafetyLayer,
    SimulatedPlant,
    SiteMonitor,
)
from cloudapc.wire import Mode, Tick

Progress = Callable[[int], None]


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happened at sample ``k``: a handover, fault, fallback, clamp, restart or
    retirement. A fault carries its verdict: timeout, crash, protocol, non-finite or shape.
    ``active``: the controller was driving the real plant when it happened."""

    k: int
    t: float
    kind: str
    controller: str
    detail: str = ""
    verdict: str | None = None
    active: bool = False


@dataclass(frozen=True, slots=True)
class HorizonRecord:
    """One evaluation horizon: the controller that ran most of it, every score, the winner."""

    index: int
    start: float
    end: float
    active: str
    scores: dict[str, Score]
    winner: str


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

    @property
    def sse(self) -> np.ndarray:
        """Per-output SSE over samples 1..N on the real plant (eq. min sse total), ``(n_y,)``."""
        return sse_per_output(self.r[1:], self.y[1:])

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
    def selected(self) -> list[str]:
        """The controller that ran each horizon (most of it, after a mid-horizon fallback)."""
        return [h.active for h in self.horizons]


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
) -> RunResult:
    """Run ``scenario`` on its simulated plant with started ``sessions``.

    ``compete``: run every session in shadow and hand the plant over at each horizon's end; if
    False only ``initial`` controls (the local PI standing by as fallback), the seed's
    "controller alone". A session with a verdict is excluded for the rest of the horizon and
    restarted before the next one, at most ``site.max_restarts`` times a run.
    ``recorder``: the ledger, written at each horizon's end. ``ratings``: the vendors' ratings
    so far (neutral without), held against the site's ``min_rating`` and updated as each
    horizon ends.
    """
    started = time.perf_counter()
    model = scenario.model
    by_name = {s.name: s for s in sessions}
    if LOCAL_PI_NAME not in by_name:
        raise ValueError("the local PI must be among the sessions: it is the fallback")
    if initial not in by_name:
        raise ValueError(f"no session {initial!r} to start with")
    local = by_name[LOCAL_PI_NAME]
    spec = scenario_spec(scenario)
    gains = scenario.input_gains()
    true_plant = model.with_input_gains(gains) if any(g != 1.0 for g in gains) else model
    N, Ne, dt = scenario.n_samples, scenario.horizon_samples, model.dt
    d = scenario.disturbance_samples()
    r = scenario.setpoint_samples()
    plant = SimulatedPlant(true_plant, d)
    injector = FaultInjector(model, scenario.faults)  # the simulated site's faults
    monitor = SiteMonitor(model, scenario.site.sensor_tolerance, scenario.site.clear_samples)
    observer = None if scenario.disturbance_measured else DisturbanceObserver(model)
    dwell = scenario.site.min_dwell_h
    safety = SafetyLayer(model.u_min.tolist(), model.u_max.tolist(), model.du_max.tolist())
    policy = policy_of(scenario)
    ratings = ratings if ratings is not None else RatingBook()
    infos = {s.name: s.info for s in sessions}
    horizon_hours = scenario.horizon_samples * scenario.sample_hours
    recorded = 0  # events already in the ledger
    out = list(model.output_states)
    y_lo, y_hi = bounds = output_bounds(model)
    output_names = {s.name for s in model.outputs}
    budget = tick_budget(scenario)

    shadows = {s.name for s in sessions} if compete else set()
    x_sh = {n: model.x_nominal.tolist() for n in shadows}
    u_sh = {n: model.u_nominal.tolist() for n in shadows}
    acc = {s.name: IndexAccumulator(scenario.W_e, scenario.W_u) for s in sessions}
    clamps = dict.fromkeys(by_name, 0)
    excluded: set[str] = set()    # a verdict this horizon: no more ticks until the restart
    retired: set[str] = set()     # out of restarts, or failed to restart: out for the run
    restarts = dict.fromkeys(by_name, 0)

    Y = np.empty((N + 1, model.n_y))
    U = np.empty((N, model.n_u))
    Y[0] = plant.measure()
    Y_site = np.empty((N + 1, model.n_y))
    D_sh = np.empty((N, model.n_d))
    Ysh = {n: np.empty((N + 1, model.n_y)) for n in shadows}
    Ush = {n: np.empty((N, model.n_u)) for n in shadows}
    for n in shadows:
        Ysh[n][0] = [x_sh[n][i] for i in out]
    active_log: list[str] = []
    horizons: list[HorizonRecord] = []
    events: list[Event] = []
    clock = _Clock()

    current_limits: ConstraintsUpdate | None = None  # None: the spec's own limits
    u_applied = model.u_nominal.tolist()
    active = initial
    pending_handover = True
    last_switch: int | None = None  # the last handover or fallback, for the dwell time
    link_was_down = False
    site_fallback = False  # the last fallback was for a site fault, not the vendor's
    resync_due = False     # selector.resync_shadows, at the sample after a horizon's end
    paused = 0            # samples of this horizon the shadows were not scored
    d_prev = model.d_nominal.tolist()  # the disturbance over the last sample, as the site knows it

    for k in range(N):
        t = k * dt
        limits = scenario.limits_from(k)
        if limits is not None:  # new MV limits: the site enforces them, every controller hears
            current_limits = limits
            safety.u_min, safety.u_max = list(limits.u_min), list(limits.u_max)
            safety.du_max = list(limits.du_max)
            events.append(Event(k, t, "constraints", "site", limits.model_dump_json()))
            for s in sessions:
                if s.name in excluded or s.name in retired:
                    continue
                fault = s.constraints(limits, budget)
                if fault is not None:
                    acc[s.name].faults.append(f"crash: {fault}")
                    events.append(Event(k, t, "fault", s.name, fault, "crash",
                                        active=s.name == active))
                    if s.name != LOCAL_PI_NAME:
                        s.stop()
                        excluded.add(s.name)
        # -- the site: check every measurement before anyone sees it ------------------------
        z = injector.read(k, plant.measure())
        seen = monitor.first(z) if k == 0 else monitor.sensors(z, u_applied, d_prev)
        for f in seen.found:
            events.append(Event(k, t, "site-fault", "site", f.text()))
        for name in seen.cleared:
            events.append(Event(k, t, "fault-cleared", "site", f"{name}: readings pass every "
                                f"check again"))
        link_down = injector.link_down(k)
        if link_down != link_was_down:
            events.append(Event(k, t, "site-fault" if link_down else "fault-cleared", "site",
                                "link to the cloud lost: no answer within the sample (watchdog)"
                                if link_down else "link to the cloud back"))
            link_was_down = link_down
        y = seen.y
        Y_site[k] = y
        sensor_fault = bool(seen.faulty & output_names)
        if resync_due and not sensor_fault:  # every shadow copy set to the measured plant
            for n in shadows:
                for j, i in enumerate(out):
                    x_sh[n][i] = y[j]
                u_sh[n] = list(u_applied)
        resync_due = False
        if observer is not None:  # the disturbance as the selector estimates it
            if k > 0:
                observer.predict(u_applied)
            if not sensor_fault:  # never corrected with the site's stand-in for a reading
                observer.correct(y)
            d_k = observer.d
        else:
            d_k = plant.disturbance(k)
        d_prev = d_k
        # no vendor is scored on data the cloud did not get or the site does not trust
        pause = link_down or (observer is not None and sensor_fault)
        if pause and shadows:
            paused += 1
        r_k = tuple(r[k].tolist())
        r_next = r[k + 1].tolist()
        obs = Observation.model_construct(k=k, t=t, y=tuple(y), r=r_k, u_prev=tuple(u_applied))

        # -- every tick goes out before any answer is awaited --------------------------------
        live = [s for s in sessions if s.name not in excluded and s.name not in retired
                and not (link_down and s.name != LOCAL_PI_NAME)]  # nothing reaches the cloud
        sent: dict[str, int] = {}
        for s in live:
            name = s.name
            shadow = None
            if name in shadows and not pause:
                shadow = shadow_observation(k, t, x_sh[name], u_sh[name], r_k, out)
            mode: Mode = ("observe" if name != active else
                          "handover" if pending_handover else "step")
            sent[name] = time.perf_counter_ns()
            s.submit(Tick.model_construct(k=k, shadow=shadow, real=obs, mode=mode), budget)
        answers: dict[str, TickResult] = {}
        for s in live:  # each judged by its own budget, however long another one took
            answers[s.name] = res = s.collect()
            clock.add(s.name, "tick", time.perf_counter_ns() - sent[s.name])
            if res.cpu_ns is not None:  # what the kernel counted to its sandbox
                clock.add(s.name, "cpu", res.cpu_ns)
        pending_handover = False

        # -- verdicts ------------------------------------------------------------------------
        for name, res in answers.items():
            if res.verdict is not None:
                acc[name].faults.append(f"{res.verdict}: {res.detail}")
                events.append(Event(k, t, "fault", name, res.detail, res.verdict,
                                    active=name == active))
                if name != LOCAL_PI_NAME:
                    by_name[name].stop()
                    excluded.add(name)

        # -- shadows: each controller's own loop on the selector's model ---------------------
        D_sh[k] = d_k
        for name in shadows if pause else ():  # held, and not scored
            Ysh[name][k + 1] = Ysh[name][k]
            Ush[name][k] = u_sh[name]
        for name in shadows if not pause else ():
            got = answers.get(name)  # none (excluded or faulted): the shadow input is held
            x_sh[name], u_sh[name], Ysh[name][k + 1] = shadow_move(
                model, safety, acc[name], x_sh[name], u_sh[name],
                got.shadow_u if got is not None else None, d_k, r_next, bounds)
            Ush[name][k] = u_sh[name]

        # -- the real plant ------------------------------------------------------------------
        mine = answers.get(active)
        real = mine.u if mine is not None and mine.verdict is None else None
        why = None
        if active != LOCAL_PI_NAME:
            if seen.faulty:
                why = f"site fault on {', '.join(sorted(seen.faulty))}"
            elif link_down:
                why = f"watchdog: no move from {active} (link to the cloud lost)"
            elif real is None:
                why = f"after a fault of {active}"
        if why is not None:
            events.append(Event(k, t, "fallback", LOCAL_PI_NAME, why, active=True))
            site_fallback = real is not None or link_down  # not the vendor's own fault
            active = LOCAL_PI_NAME
            last_switch = k
            local.submit(Tick(k=k, shadow=None, real=obs, mode="handover"), budget)
            back = local.collect()
            real = back.u
            if back.verdict is not None:
                acc[LOCAL_PI_NAME].faults.append(f"{back.verdict}: {back.detail}")
                events.append(Event(k, t, "fault", LOCAL_PI_NAME, back.detail, back.verdict,
                                    active=True))
        if real is None:  # the local PI itself failed: hold the input, the safest move there is
            real = u_applied
        applied, clamped = safety.clamp(real, u_applied)
        if clamped:
            clamps[active] += 1
            events.append(Event(k, t, "clamp", active, f"{real} -> {applied}", active=True))
        moved = injector.actuate(k, applied, u_applied)  # where the actuators really went
        plant.apply(moved, k)
        act = monitor.actuators(applied, moved)
        for f in act.found:
            events.append(Event(k, t, "site-fault", "site", f.text()))
        for name in act.cleared:
            events.append(Event(k, t, "fault-cleared", "site", f"{name}: follows its command "
                                f"again"))
        u_applied = moved
        U[k] = moved
        Y[k + 1] = plant.measure()
        if not all(lo <= v <= hi for v, lo, hi in zip(Y[k + 1], y_lo, y_hi, strict=True)):
            clamps[active] += 1  # the real plant outside a hard bound under this controller
            events.append(Event(k + 1, (k + 1) * dt, "output-bound", active,
                                f"y = {Y[k + 1].tolist()}", active=True))
        active_log.append(active)

        # -- the horizon's end ---------------------------------------------------------------
        if (k + 1) % Ne == 0:
            h = (k + 1) // Ne - 1
            scores: dict[str, Score] = {}
            used: dict[str, float | None] = {}  # the rating each vendor was held to
            for s in sessions:
                a = acc[s.name]
                a.violations += clamps[s.name]
                if s.name in retired and not a.faults:
                    a.faults.append("retired: out of restarts")
                if compete or s.name == active:
                    used[s.name] = None if s.name == LOCAL_PI_NAME else ratings.rating(s.name)
                    info = infos[s.name]  # as admitted: a restart cannot reprice
                    scores[s.name] = score(s.name, a, info.price, horizon_hours, policy,
                                           used[s.name], info.currency)
            if compete:
                decision = select(scores, active, LOCAL_PI_NAME, policy)
            else:  # alone: a controller the site took the plant from gets it back
                give_back = site_fallback and active != initial and initial not in retired
                decision = Decision(winner=initial if give_back else active,
                                    handover=give_back)
            ran = active_log[h * Ne:(h + 1) * Ne]  # the controller that ran most of it
            record = HorizonRecord(index=h, start=h * scenario.horizon_h,
                                   end=(h + 1) * scenario.horizon_h,
                                   active=max(dict.fromkeys(ran), key=ran.count),
                                   scores=scores, winner=decision.winner)
            horizons.append(record)
            for a in acc.values():
                a.reset()
            clamps = dict.fromkeys(by_name, 0)
            t_next = (k + 1) * dt
            for name in sorted(excluded) if k + 1 < N else ():
                if restarts[name] >= scenario.site.max_restarts:
                    retired.add(name)
                    events.append(Event(k + 1, t_next, "retired", name,
                                        f"{restarts[name]} restarts used"))
                    continue
                restarts[name] += 1
                try:
                    by_name[name].start(spec)
                    if current_limits is not None:  # the spec's limits are no longer in force
                        fault = by_name[name].constraints(current_limits, budget)
                        if fault is not None:
                            raise SessionError(fault)
                    events.append(Event(k + 1, t_next, "restart", name,
                                        f"restart {restarts[name]}"))
                except Exception as exc:  # whatever a restart raises retires only that vendor
                    by_name[name].stop()
                    retired.add(name)
                    events.append(Event(k + 1, t_next, "retired", name, str(exc)[:500]))
            excluded.clear()
            if paused:
                events.append(Event(k + 1, t_next, "unscored", "site", f"{paused} samples of "
                                    f"the horizon not scored (site fault or link loss)"))
                paused = 0
            held = None  # why the selector's choice must wait
            if monitor.faulty or link_down:
                held = (f"site fault not cleared: "
                        f"{', '.join(sorted(monitor.faulty)) or 'link to the cloud'}")
            elif last_switch is not None and (k + 1 - last_switch) * dt < dwell - 1e-9 * dt:
                held = (f"minimum dwell: {(k + 1 - last_switch) * dt:g} of {dwell:g} "
                        f"{model.time_unit} since the last switch")
            if decision.handover and decision.winner not in retired and k + 1 < N:
                if held is not None:
                    events.append(Event(k + 1, t_next, "handover-held", decision.winner, held))
                else:
                    events.append(Event(k + 1, t_next, "handover", decision.winner,
                                        f"from {active}"))
                    active = decision.winner
                    pending_handover = True
                    last_switch = k + 1
            resync_due = scenario.selector.resync_shadows  # from the next checked reading
            paid = horizon_payments(ran, scenario.sample_hours, infos, unpaid={LOCAL_PI_NAME})
            new_events = events[recorded:]
            recorded = len(events)
            if recorder is not None:  # the whole horizon in one transaction, as it ends
                recorder.horizon(record, new_events, paid, used)
            ratings.add(record, new_events, [(p.vendor, p.currency, p.amount) for p in paid])
        if progress is not None:
            progress(k + 1)

    Y_site[N] = monitor.sensors(injector.read(N, plant.measure()), u_applied, d_prev).y
    return RunResult(
        scenario=scenario, controllers=[s.name for s in sessions],
        t=np.arange(N + 1) * dt, y=Y, r=r, u=U, d=d, active=active_log,
        shadow_y=Ysh, shadow_u=Ush, horizons=horizons, events=events,
        timings_ns=clock.ns, wall_s=time.perf_counter() - started,
        hosting={s.name: s.hosting for s in sessions},
        logs={s.name: list(s.log_paths) for s in sessions if isinstance(s, SandboxSession)},
        y_site=Y_site, d_shadow=D_sh,
    )
