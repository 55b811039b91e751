"""The kit's test bench: a controller session driven in closed loop on a plant, through the
same sessions (sandbox, wire protocol, answer checks) the platform competes with, and with the
ticks of a competition.

Every check builds its experiment from ``Harness.loop``: a plant state, an applied input, a
set-point and disturbance trace, which verbs to call when; it gets back the trajectory, every
answer as the controller gave it (before any clamp), each round trip's wall time and the CPU
time its sandbox spent in and between ticks.

As in a competition, the plant is not the model the plugin is handed: a kit run's real plant
has an input-gain mismatch drawn from its seed (``plant.Mismatch``), and every tick carries the
plugin's shadow observation from its own loop on the nominal model (``cloudapc.selector.shadow``,
the very code the competition runs), beside the real one.

One harness serves a whole kit run. A check asks for a *fresh* instance where what it proves
needs one (it has seen nothing but ``init``), and otherwise for any healthy instance, which may
carry on from the previous passed check (``sessions.Sessions``): its sample index carries on,
the plant jumps to the new experiment's start, and the experiment hands it the plant again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cloudapc.conformance.loops import Loop
from cloudapc.conformance.plant import KitPlant
from cloudapc.conformance.sessions import Sessions
from cloudapc.indices import IndexAccumulator
from cloudapc.market import (
    Budget,
    InProcessSession,
    SandboxSession,
    SandboxSettings,
    Session,
)
from cloudapc.market.discovery import PluginEntry
from cloudapc.market.scaling import ScaledSandboxSession, VendorScaling
from cloudapc.market.trust import Admission
from cloudapc.model import PlantModel, output_bounds, rk4_step
from cloudapc.protocol import ConstraintsUpdate, Observation, PlantSpec
from cloudapc.scenarios.schema import SECONDS
from cloudapc.selector import ShadowCopy
from cloudapc.site import LOCAL_PI_NAME, LocalPI, SafetyLayer
from cloudapc.wire import Mode, Tick

Vec = Sequence[float] | np.ndarray
#: a value per sample k: set-points or disturbances
Schedule = Callable[[int], Any]

#: what the kit lets one answer cost, in CPU time and wall clock: generous, so that a check
#: that is not about time fails on nothing else (the latency check holds each tick's CPU time
#: against the site's budget itself)
PATIENCE = Budget.simulated(10.0, 10.0)


@dataclass
class Trace:
    """One closed-loop experiment. ``y (n+1, n_y)`` of the real plant, ``u (n, n_u)`` applied
    to it, ``raw`` the controller's real moves as answered (NaN where it was not asked),
    ``shadow`` its shadow moves likewise, ``shadow_y (n+1, n_y)`` its shadow loop's outputs on
    the nominal model; ``verdicts`` (k, verdict, detail); ``round_trip_s`` per tick."""

    y: np.ndarray
    u: np.ndarray
    raw: np.ndarray
    shadow: np.ndarray
    u_start: np.ndarray
    shadow_y: np.ndarray
    verdicts: list[tuple[int, str, str]] = field(default_factory=list)
    round_trip_s: list[float] = field(default_factory=list)
    #: the CPU time the kernel counted to the sandbox for each tick (empty in process, or
    #: where no cgroup counts it)
    cpu_s: list[float] = field(default_factory=list)
    #: between two ticks of the experiment (from one answer read to the next tick written):
    #: the CPU time the sandbox spent, and the wall clock that passed (empty where not counted)
    idle_cpu_s: list[float] = field(default_factory=list)
    idle_wall_s: list[float] = field(default_factory=list)
    #: the shadow moves the selector had to clamp, and shadow outputs outside a hard bound
    shadow_violations: int = 0

    @property
    def ok(self) -> bool:
        return not self.verdicts


@dataclass
class Target:
    """What the kit checks: an installed plugin, or the site's own local PI."""

    name: str
    plugin: PluginEntry | None

    @property
    def is_site(self) -> bool:
        return self.plugin is None


class Harness:
    """Sessions of one target on one plant, and the closed-loop experiments on it, for one
    check or a whole kit run (``end_check`` between checks, ``close`` at the end). ``seed``:
    the real plant's mismatch (``plant.Mismatch``); None runs the nominal model itself, for
    measurements that want it (the stability guard's local PI)."""

    def __init__(self, target: Target, model: PlantModel, W_e: Sequence[float] | None = None,
                 settings: SandboxSettings | None = None, admission: Admission | None = None,
                 deadline_s: float | None = None, scaled: bool = False,
                 seed: int | None = None) -> None:
        self.target = target
        #: a plugin's sessions see scaled units, as on a site with scale_for_vendors
        self.scaled = scaled
        #: the nominal model, the real plant, the spec and its limits
        self.plant = KitPlant(model, W_e, seed)
        self.admission = admission
        #: the site's tick deadline: 1 % of the sample time unless given (as in a scenario)
        self.deadline_s = deadline_s if deadline_s is not None else \
            0.01 * model.dt * SECONDS.get(model.time_unit, 1.0)
        self.settings = settings or SandboxSettings()
        #: the sessions the current check asked for
        self.opened: list[Session] = []
        #: sessions that cannot be carried on: a verdict, or limits other than the spec's
        self._spoiled: set[int] = set()
        self._scaling: VendorScaling | None = None
        self.sessions = Sessions(self._new_session, self.spec)
        #: the step response of every output, when a check measured them (``bandwidth`` does):
        #: the figures the stability guard switches by (docs/stability.md)
        self.measured: tuple[Loop, ...] = ()

    @property
    def spec(self) -> PlantSpec:
        """The spec the plugin's sessions start on (in physical units)."""
        return self.plant.spec

    # -- sessions ------------------------------------------------------------------------------

    def _new_session(self, spec: PlantSpec | None = None) -> Session:
        """A session of the target, not started: the production sandbox for a plugin, in
        process for the site."""
        n_u = self.plant.model.n_u
        s: Session
        if self.target.plugin is None:
            s = InProcessSession(LOCAL_PI_NAME, LocalPI, n_u, hosting="site")
        elif self.scaled:  # the answers come back in physical units, as the checks read them
            if spec is not None:
                scaling = VendorScaling.of(spec)
            else:  # once per run: it serialises a scaled CasADi function
                self._scaling = scaling = self._scaling or VendorScaling.of(self.spec)
            s = ScaledSandboxSession(scaling, self.target.plugin, n_u, self.settings)
        else:
            s = SandboxSession(self.target.plugin, n_u, self.settings)
        return s

    def plan(self, n: int) -> None:
        """The run will start ``n`` sessions: start them ahead, in the background (a plugin's
        only: the site's local PI starts in process at once)."""
        if self.target.plugin is not None:
            self.sessions.plan(n)

    @property
    def starts(self) -> int:
        """How many sessions this harness has started."""
        return self.sessions.starts

    def session(self, spec: PlantSpec | None = None, fresh: bool = False) -> Session:
        """A started session. ``fresh``: an instance that has seen nothing but ``init``;
        otherwise any healthy one, which may carry on from the previous passed check (its
        controller state, sample index and limits). With ``spec``, a new one on that spec."""
        if spec is not None:  # never carried on: another spec
            s = self._new_session(spec)
            self.opened.append(s)
            self._spoiled.add(id(s))
            s.start(spec)
        else:
            s = self.sessions.take(fresh)
            self.opened.append(s)
        return s

    def end_check(self, passed: bool) -> None:
        """Between checks: the last healthy session of a passed check is carried on, every other
        one is closed (in the background)."""
        keep = None
        if passed:
            keep = next((s for s in reversed(self.opened) if id(s) not in self._spoiled), None)
        for s in self.opened:
            if s is not keep:
                self._spoiled.discard(id(s))
                self.sessions.retire(s)
        if keep is not None:
            self.sessions.keep(keep)
        self.opened.clear()
        self.measured = ()

    def close(self) -> None:
        for s in self.opened:
            self._spoiled.discard(id(s))
            self.sessions.retire(s)
        self.opened.clear()
        self.sessions.close()

    # -- the experiments ------------------------------------------------------------------------

    def loop(
        self,
        session: Session,
        n: int,
        x0: Vec | None = None,
        u0: Vec | None = None,
        r: Schedule | None = None,
        d: Schedule | None = None,
        observe_first: int = 0,
        constraints_at: dict[int, ConstraintsUpdate] | None = None,
        modes: Callable[[int], Mode] | None = None,
        pauses: Callable[[int], float] | None = None,
        alone: bool = False,
    ) -> Trace:
        """``n`` samples in closed loop on the real plant. For ``observe_first`` samples the
        controller only observes while ``u0`` stays applied; then ``handover`` and ``step``.
        Every tick also carries the shadow observation of the controller's own loop on the
        nominal model, which starts where the plant does (as a competition's shadow copies
        start where the plant does) and advances with its shadow moves; ``alone``: none, as in
        a competition's run of a controller alone (``shadow_y`` is NaN). Moves are applied
        clamped by the site's safety layer to the limits in force. ``modes`` gives the verb of
        each sample instead (observe, handover, step); ``pauses`` the seconds to wait before a
        sample's tick (a competition's pace is not the kit's). Schedules, the trace and its
        verdicts count the experiment's samples ``i`` from 0; the controller sees the session's
        sample index ``k``, which carries on from its earlier experiments."""
        m, out = self.plant.model, self.plant.out
        k0 = self.sessions.k_next.get(id(session), 0)
        x = list(m.x_nominal if x0 is None else x0)
        u = np.asarray(m.u_nominal if u0 is None else u0, dtype=float).tolist()
        r = r or (lambda k: m.x_nominal[out].tolist())
        d = d or (lambda k: m.d_nominal.tolist())
        safety = self.plant.safety()
        trace = Trace(np.empty((n + 1, m.n_y)), np.empty((n, m.n_u)),
                      np.full((n, m.n_u), np.nan), np.full((n, m.n_u), np.nan),
                      np.asarray(u, dtype=float), np.full((n + 1, m.n_y), np.nan))
        run = _Experiment(self, session, safety, trace, x, u, alone)
        for i in range(n):
            if constraints_at and i in constraints_at:
                c = constraints_at[i]
                safety.set_limits(c)
                fault = session.constraints(c, PATIENCE)
                if fault is not None:
                    trace.verdicts.append((i, "crash", fault))
                    break
            mode: Mode = (modes(i) if modes is not None else "observe" if i < observe_first
                          else "handover" if i == observe_first else "step")
            if pauses is not None and pauses(i) > 0:
                time.sleep(pauses(i))
            if not run.sample(i, k0 + i, mode, tuple(r(i)), list(d(i)), list(r(i + 1))):
                break
        trace.shadow_violations = 0 if run.shadow is None else run.shadow_acc.violations
        self._ended(session, k0 + len(trace.round_trip_s), trace, self.plant.at_spec(safety))
        return trace

    def _ended(self, session: Session, k_next: int, trace: Trace, at_spec: bool) -> None:
        """After an experiment: the session's next sample index; a session with a verdict, or
        left with limits other than the spec's, is not carried on; a trace with a verdict is
        cut at it."""
        self.sessions.k_next[id(session)] = k_next
        if trace.verdicts or not at_spec:
            self._spoiled.add(id(session))
        if trace.verdicts:
            last = trace.verdicts[-1][0]  # cut the arrays at the fault
            trace.y, trace.u = trace.y[:last + 1], trace.u[:last]
            trace.raw, trace.shadow = trace.raw[:last], trace.shadow[:last]
            trace.shadow_y = trace.shadow_y[:last + 1]


class _Experiment:
    """One closed-loop experiment's state: the real plant (its state and the input applied to
    it) and the controller's shadow loop on the nominal model, which starts where the plant
    does (as a competition's shadow copies start where the plant does) and advances with its
    shadow moves by the competition's own code (none: ``alone``)."""

    def __init__(self, harness: Harness, session: Session, safety: SafetyLayer, trace: Trace,
                 x: list[float], u: list[float], alone: bool) -> None:
        self.h, self.session, self.safety, self.trace = harness, session, safety, trace
        self.x, self.u = x, u
        m = harness.plant.model
        self.shadow = None if alone else ShadowCopy(m, x, u, output_bounds(m))
        self.shadow_acc = IndexAccumulator((1.0,) * m.n_y, (0.0,) * m.n_u)
        trace.y[0] = harness.plant.y_of(x)
        if self.shadow is not None:
            trace.shadow_y[0] = trace.y[0]
        self.clock = _Idle(session)

    def sample(self, i: int, k: int, mode: Mode, r: tuple[float, ...], d: list[float],
               r_next: list[float]) -> bool:
        """Sample ``i`` of the experiment (``k`` of the session); False: a verdict ends it."""
        plant, trace, shadow = self.h.plant, self.trace, self.shadow
        m = plant.model
        real = Observation(k=k, t=k * m.dt, y=tuple(plant.y_of(self.x)), r=r,
                           u_prev=tuple(self.u))
        self.clock.before(trace, i > 0)
        t0 = time.perf_counter()
        self.session.submit(Tick(k=k, shadow=None if shadow is None else
                                 shadow.observation(k, k * m.dt, r), real=real, mode=mode),
                            PATIENCE)
        res = self.session.collect()
        trace.round_trip_s.append(time.perf_counter() - t0)
        self.clock.after()
        if res.cpu_ns is not None:
            trace.cpu_s.append(res.cpu_ns / 1e9)
        if res.verdict is not None:
            trace.verdicts.append((i, res.verdict, res.detail))
            return False
        if shadow is not None:
            trace.shadow_y[i + 1] = shadow.advance(res.shadow_u, d, r_next, self.safety,
                                                   self.shadow_acc)
        if res.shadow_u is not None:
            trace.shadow[i] = res.shadow_u
        if mode != "observe":
            if res.u is None:
                trace.verdicts.append((i, "protocol", f"no real move in {mode}"))
                return False
            trace.raw[i] = res.u
            self.u, _ = self.safety.clamp(res.u, self.u)
        self.x = rk4_step(plant.real, self.x, self.u, d, m.dt)
        trace.u[i] = self.u
        trace.y[i + 1] = plant.y_of(self.x)
        return True


def sandbox_cpu_ns(session: Session) -> int | None:
    """The CPU time the kernel has counted to ``session``'s whole sandbox so far, in ns; None
    in process or where no cgroup counts it (between ticks: ``TickResult.cpu_ns`` counts each
    tick's)."""
    return session.cpu_ns() if isinstance(session, SandboxSession) else None


class _Idle:
    """The CPU time a sandbox spends between its ticks, when it has nothing to answer."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.cpu = sandbox_cpu_ns(session)
        self.wall = time.perf_counter()

    def before(self, trace: Trace, count: bool) -> None:
        """A tick is about to be written: the gap since the last answer, if ``count``."""
        cpu, wall = sandbox_cpu_ns(self.session), time.perf_counter()
        if count and cpu is not None and self.cpu is not None:
            trace.idle_cpu_s.append((cpu - self.cpu) / 1e9)
            trace.idle_wall_s.append(wall - self.wall)

    def after(self) -> None:
        """Its answer was read."""
        self.cpu, self.wall = sandbox_cpu_ns(self.session), time.perf_counter()
