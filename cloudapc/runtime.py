"""The competition loop: site, vendor sessions, selector and (later) ledger wired together.

Once per sample ``k`` (DESIGN.md, the seed's Fig. 1): the site measures the plant; every session
gets its shadow observation and answers a shadow move, which the selector clamps, scores and
integrates on its copy of the plant model; the active session gets the real observation and
answers the real move (the others observe it); the safety layer clamps the real move, and any
fault hands the plant to the local PI within the same sample. At each horizon's end the
selector ranks the eligible controllers and the winner takes over bumplessly.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from cloudapc.market import Session, find_plugin, installed_plugins, load_controller
from cloudapc.model import rk4_step
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import Observation, PlantSpec
from cloudapc.scenarios import Scenario
from cloudapc.selector import (
    Decision,
    IndexAccumulator,
    Policy,
    Score,
    score,
    select,
    sse_per_output,
)
from cloudapc.site import LOCAL_PI_NAME, LocalPI, SafetyLayer, SimulatedPlant

Progress = Callable[[int], None]


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happened at sample ``k``: a handover, fault, fallback or clamp."""

    k: int
    t: float
    kind: str
    controller: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class HorizonRecord:
    """One evaluation horizon: who was active at its start, every score, and the winner."""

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
    def selected(self) -> list[str]:
        """The controller active at the start of each horizon."""
        return [h.active for h in self.horizons]


def scenario_spec(scenario: Scenario) -> PlantSpec:
    """The plant spec handed to every vendor for this scenario."""
    return plant_spec(scenario.model, scenario.W_e, scenario.W_u)


def controller_names(requested: Sequence[str] | None = None) -> list[str]:
    """The local PI first, then the requested plugins (all installed ones by default)."""
    names = [p.name for p in installed_plugins()] if requested is None else list(requested)
    return [LOCAL_PI_NAME] + [n for n in names if n != LOCAL_PI_NAME]


def open_sessions(names: Sequence[str], spec: PlantSpec) -> list[Session]:
    """Fresh, initialised sessions; the local PI is always among them, first."""
    n_u = len(spec.inputs)
    sessions = []
    for name in controller_names(names):
        if name == LOCAL_PI_NAME:
            session = Session(name, LocalPI(), n_u)
        else:
            session = Session(name, load_controller(find_plugin(name)), n_u)
        session.init(spec)
        sessions.append(session)
    return sessions


class _Clock:
    """Per-controller, per-verb call times, for the benchmark."""

    def __init__(self) -> None:
        self.ns: dict[str, dict[str, list[int]]] = {}

    def add(self, name: str, verb: str, t0: int) -> None:
        self.ns.setdefault(name, {}).setdefault(verb, []).append(time.perf_counter_ns() - t0)


def run(
    scenario: Scenario,
    sessions: Sequence[Session],
    initial: str = LOCAL_PI_NAME,
    compete: bool = True,
    progress: Progress | None = None,
) -> RunResult:
    """Run ``scenario`` on its simulated plant.

    ``compete``: run every session in shadow and hand the plant over at each horizon's end; if
    False only ``initial`` controls (the local PI standing by as fallback), the seed's
    "controller alone".
    """
    started = time.perf_counter()
    model = scenario.model
    by_name = {s.name: s for s in sessions}
    if LOCAL_PI_NAME not in by_name:
        raise ValueError("the local PI must be among the sessions: it is the fallback")
    if initial not in by_name:
        raise ValueError(f"no session {initial!r} to start with")
    local = by_name[LOCAL_PI_NAME]
    gains = scenario.input_gains()
    true_plant = model.with_input_gains(gains) if any(g != 1.0 for g in gains) else model
    N, Ne, dt = scenario.n_samples, scenario.horizon_samples, model.dt
    d = scenario.disturbance_samples()
    r = scenario.setpoint_samples()
    plant = SimulatedPlant(true_plant, d)
    safety = SafetyLayer(model.u_min.tolist(), model.u_max.tolist(), model.du_max.tolist())
    policy = Policy(index=scenario.selector.index, price_weight=scenario.selector.price_weight)
    out = list(model.output_states)

    shadows = list(sessions) if compete else []
    x_sh = {s.name: model.x_nominal.tolist() for s in shadows}
    u_sh = {s.name: model.u_nominal.tolist() for s in shadows}
    acc = {s.name: IndexAccumulator(scenario.W_e, scenario.W_u) for s in sessions}
    clamps = dict.fromkeys(by_name, 0)

    Y = np.empty((N + 1, model.n_y))
    U = np.empty((N, model.n_u))
    Y[0] = plant.measure()
    Ysh = {s.name: np.empty((N + 1, model.n_y)) for s in shadows}
    Ush = {s.name: np.empty((N, model.n_u)) for s in shadows}
    for s in shadows:
        Ysh[s.name][0] = [x_sh[s.name][i] for i in out]
    active_log: list[str] = []
    horizons: list[HorizonRecord] = []
    events: list[Event] = []
    clock = _Clock()

    u_applied = model.u_nominal.tolist()
    active = initial
    horizon_active = active
    pending_handover = True

    for k in range(N):
        t = k * dt
        y = plant.measure()
        r_k = tuple(r[k].tolist())
        r_next = r[k + 1].tolist()
        d_k = plant.disturbance(k)

        # -- shadows: each controller's own loop on the selector's model -----------------------
        for s in shadows:
            name = s.name
            y_s = [x_sh[name][i] for i in out]
            t0 = time.perf_counter_ns()
            move, fault = s.shadow_step(
                Observation(k=k, t=t, y=tuple(y_s), r=r_k, u_prev=tuple(u_sh[name])))
            clock.add(name, "shadow_step", t0)
            if fault is not None:
                acc[name].faults.append(fault)
                events.append(Event(k, t, "fault", name, f"shadow: {fault}"))
                move = u_sh[name]  # the shadow input is held
            else:
                move, clamped = safety.clamp(move, u_sh[name])  # type: ignore[arg-type]
                if clamped:
                    acc[name].violations += 1
            du = [a - b for a, b in zip(move, u_sh[name], strict=True)]
            x_sh[name] = rk4_step(model, x_sh[name], move, d_k, dt)
            u_sh[name] = move
            y_next = [x_sh[name][i] for i in out]
            acc[name].add(r_next, y_next, du)
            Ysh[name][k + 1] = y_next
            Ush[name][k] = move

        # -- the real plant ------------------------------------------------------------------
        obs = Observation(k=k, t=t, y=tuple(y), r=r_k, u_prev=tuple(u_applied))
        real: list[float] | None = None
        for s in sessions:
            name = s.name
            if name != active:
                t0 = time.perf_counter_ns()
                fault = s.observe(obs)
                clock.add(name, "observe", t0)
                if fault is not None:
                    acc[name].faults.append(fault)
                    events.append(Event(k, t, "fault", name, fault))
                continue
            fault = s.handover(obs) if pending_handover else None
            if fault is None:
                t0 = time.perf_counter_ns()
                real, fault = s.step(obs)
                clock.add(name, "step", t0)
            if fault is not None:
                acc[name].faults.append(fault)
                events.append(Event(k, t, "fault", name, fault))
                real = None
        pending_handover = False
        if real is None and active != LOCAL_PI_NAME:
            events.append(Event(k, t, "fallback", LOCAL_PI_NAME, f"after a fault of {active}"))
            active = LOCAL_PI_NAME
            local.handover(obs)
            real, fault = local.step(obs)
        if real is None:  # the local PI itself failed: hold the input, the safest move there is
            events.append(Event(k, t, "fault", LOCAL_PI_NAME, "no move; input held"))
            real = u_applied
        applied, clamped = safety.clamp(real, u_applied)
        if clamped:
            clamps[active] += 1
            events.append(Event(k, t, "clamp", active, f"{real} -> {applied}"))
        plant.apply(applied, k)
        u_applied = applied
        U[k] = applied
        Y[k + 1] = plant.measure()
        active_log.append(active)

        # -- the horizon's end ---------------------------------------------------------------
        if (k + 1) % Ne == 0:
            h = (k + 1) // Ne - 1
            scores = {}
            for s in sessions:
                a = acc[s.name]
                a.violations += clamps[s.name]
                if compete or s.name == active:
                    scores[s.name] = score(s.name, a, s.info.price, scenario.horizon_h, policy)
            decision = (select(scores, active, LOCAL_PI_NAME) if compete
                        else Decision(winner=active, handover=False))
            horizons.append(HorizonRecord(index=h, start=h * scenario.horizon_h,
                                          end=(h + 1) * scenario.horizon_h,
                                          active=horizon_active, scores=scores,
                                          winner=decision.winner))
            for a in acc.values():
                a.reset()
            clamps = dict.fromkeys(by_name, 0)
            if decision.handover:
                events.append(Event(k + 1, (k + 1) * dt, "handover", decision.winner,
                                    f"from {active}"))
                active = decision.winner
                pending_handover = True
            horizon_active = active
            if scenario.selector.resync_shadows:
                y_now = plant.measure()
                for s in shadows:
                    for j, i in enumerate(out):
                        x_sh[s.name][i] = y_now[j]
                    u_sh[s.name] = list(u_applied)
        if progress is not None:
            progress(k + 1)

    return RunResult(
        scenario=scenario, controllers=[s.name for s in sessions],
        t=np.arange(N + 1) * dt, y=Y, r=r, u=U, d=d, active=active_log,
        shadow_y=Ysh, shadow_u=Ush, horizons=horizons, events=events,
        timings_ns=clock.ns, wall_s=time.perf_counter() - started,
    )


@dataclass
class Competition:
    """The platform run and, for the seed's Table 2, each controller alone."""

    platform: RunResult
    alone: dict[str, RunResult]


def compete(
    scenario: Scenario,
    names: Sequence[str] | None = None,
    alone: bool = True,
    progress: Callable[[str, int], None] | None = None,
) -> Competition:
    """Run the platform on ``scenario`` with the named controllers (all installed by default)."""
    spec = scenario_spec(scenario)
    chosen = controller_names(names)

    def tick(label: str) -> Progress | None:
        return None if progress is None else (lambda k: progress(label, k))

    platform = run(scenario, open_sessions(chosen, spec), progress=tick("platform"))
    results: dict[str, RunResult] = {}
    if alone:
        for name in chosen:
            sessions = open_sessions([name], spec)
            results[name] = run(scenario, sessions, initial=name, compete=False,
                                progress=tick(name))
    return Competition(platform=platform, alone=results)
