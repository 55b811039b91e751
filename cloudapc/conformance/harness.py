"""The kit's test bench: a controller session driven in closed loop on a plant model, through
the same sessions (sandbox, wire protocol, answer checks) the platform competes with.

Every check builds its experiment from ``Harness.loop``: a plant state, an applied input, a
set-point and disturbance trace, which verbs to call when; it gets back the trajectory, every
answer as the controller gave it (before any clamp) and each round trip's wall time.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cloudapc.conformance.response import Loop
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
from cloudapc.model import PlantModel, rk4_step
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import ConstraintsUpdate, Observation, PlantSpec
from cloudapc.scenarios.schema import SECONDS
from cloudapc.site import LOCAL_PI_NAME, LocalPI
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
    """One closed-loop experiment. ``y (n+1, n_y)``, ``u (n, n_u)`` applied, ``raw`` the
    controller's real moves as answered (NaN where it was not asked), ``shadow`` its shadow
    moves likewise; ``verdicts`` (k, verdict, detail); ``round_trip_s`` per tick."""

    y: np.ndarray
    u: np.ndarray
    raw: np.ndarray
    shadow: np.ndarray
    u_start: np.ndarray
    verdicts: list[tuple[int, str, str]] = field(default_factory=list)
    round_trip_s: list[float] = field(default_factory=list)
    #: the CPU time the kernel counted to the sandbox for each tick (empty in process, or
    #: where no cgroup counts it)
    cpu_s: list[float] = field(default_factory=list)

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
    """Sessions of one target on one plant, and the closed-loop experiments on its model."""

    def __init__(self, target: Target, model: PlantModel, W_e: Sequence[float] | None = None,
                 settings: SandboxSettings | None = None, admission: Admission | None = None,
                 deadline_s: float | None = None, scaled: bool = False) -> None:
        self.target = target
        #: a plugin's sessions see scaled units, as on a site with scale_for_vendors
        self.scaled = scaled
        self.model = model
        self.admission = admission
        #: the site's tick deadline: 1 % of the sample time unless given (as in a scenario)
        self.deadline_s = deadline_s if deadline_s is not None else \
            0.01 * model.dt * SECONDS.get(model.time_unit, 1.0)
        self.W_e = tuple(W_e) if W_e is not None else (1.0,) * model.n_y
        self.spec: PlantSpec = plant_spec(model, self.W_e)
        self.settings = settings or SandboxSettings()
        self.out = list(model.output_states)
        self.du_max = np.asarray(model.rate_limits, dtype=float)
        self.u_min = model.u_min.astype(float)
        self.u_max = model.u_max.astype(float)
        self.opened: list[Session] = []
        #: the step response of every output, when a check measured them (``bandwidth`` does):
        #: the figures the stability guard switches by (docs/stability.md)
        self.measured: tuple[Loop, ...] = ()

    # -- sessions ------------------------------------------------------------------------------

    def session(self, spec: PlantSpec | None = None) -> Session:
        """A started session: the production sandbox for a plugin, in process for the site."""
        n_u = self.model.n_u
        s: Session
        if self.target.plugin is None:
            s = InProcessSession(LOCAL_PI_NAME, LocalPI, n_u, hosting="site")
        elif self.scaled:  # the answers come back in physical units, as the checks read them
            s = ScaledSandboxSession(VendorScaling.of(spec or self.spec), self.target.plugin,
                                     n_u, self.settings)
        else:
            s = SandboxSession(self.target.plugin, n_u, self.settings)
        self.opened.append(s)
        s.start(spec or self.spec)
        return s

    def close(self) -> None:
        for s in self.opened:
            s.close()
        self.opened.clear()

    # -- the plant -----------------------------------------------------------------------------

    def y_of(self, x: Vec) -> list[float]:
        return [float(x[i]) for i in self.out]

    def steady_input(self, x: Vec, d: Vec) -> np.ndarray:
        """An input that holds ``x`` (least squares on the linearisation around it)."""
        u = self.model.u_nominal.astype(float)
        for _ in range(5):  # Newton steps (one suffices for a plant affine in its inputs)
            lin = self.model.linearise(x0=list(x), u0=u.tolist(), d0=list(d))
            xdot = np.asarray(self.model._rhs(list(x), u.tolist(), list(d)), dtype=float)
            du, *_ = np.linalg.lstsq(lin.B, -xdot, rcond=None)
            u = u + du
            if np.max(np.abs(du)) < 1e-12:
                break
        return np.clip(u, self.u_min, self.u_max)

    def loop(
        self,
        session: Session,
        n: int,
        x0: Vec | None = None,
        u0: Vec | None = None,
        r: Schedule | None = None,
        d: Schedule | None = None,
        observe_first: int = 0,
        shadow: bool = False,
        constraints_at: dict[int, ConstraintsUpdate] | None = None,
        clamp: bool = True,
        modes: Callable[[int], Mode] | None = None,
    ) -> Trace:
        """``n`` samples in closed loop on the nominal model. For ``observe_first`` samples the
        controller only observes while ``u0`` stays applied; then ``handover`` and ``step``.
        With ``shadow`` each tick also asks a shadow move on the same observation. Moves are
        applied clamped to the limits in force (as the site does) unless ``clamp`` is off.
        ``modes`` gives the verb of each sample instead (observe, handover, step)."""
        m = self.model
        x = list(m.x_nominal if x0 is None else x0)
        u = np.asarray(m.u_nominal if u0 is None else u0, dtype=float)
        r = r or (lambda k: m.x_nominal[self.out].tolist())
        d = d or (lambda k: m.d_nominal.tolist())
        lo, hi, rate = self.u_min.copy(), self.u_max.copy(), self.du_max.copy()
        Y = np.empty((n + 1, m.n_y))
        U = np.empty((n, m.n_u))
        raw = np.full((n, m.n_u), np.nan)
        sh = np.full((n, m.n_u), np.nan)
        trace = Trace(Y, U, raw, sh, u.copy())
        Y[0] = self.y_of(x)
        for k in range(n):
            if constraints_at and k in constraints_at:
                c = constraints_at[k]
                lo, hi = np.asarray(c.u_min), np.asarray(c.u_max)
                rate = np.asarray(c.du_max)
                fault = session.constraints(c, PATIENCE)
                if fault is not None:
                    trace.verdicts.append((k, "crash", fault))
                    break
            obs = Observation(k=k, t=k * m.dt, y=tuple(self.y_of(x)), r=tuple(r(k)),
                              u_prev=tuple(u.tolist()))
            mode: Mode = (modes(k) if modes is not None else "observe" if k < observe_first
                          else "handover" if k == observe_first else "step")
            t0 = time.perf_counter()
            session.submit(Tick(k=k, shadow=obs if shadow else None, real=obs, mode=mode),
                           PATIENCE)
            res = session.collect()
            trace.round_trip_s.append(time.perf_counter() - t0)
            if res.cpu_ns is not None:
                trace.cpu_s.append(res.cpu_ns / 1e9)
            if res.verdict is not None:
                trace.verdicts.append((k, res.verdict, res.detail))
                break
            if res.shadow_u is not None:
                sh[k] = res.shadow_u
            if mode != "observe":
                if res.u is None:
                    trace.verdicts.append((k, "protocol", f"no real move in {mode}"))
                    break
                raw[k] = res.u
                move = np.asarray(res.u, dtype=float)
                if clamp:
                    move = np.clip(np.clip(move, u - rate, u + rate), lo, hi)
                u = move
            x = rk4_step(m, x, u.tolist(), list(d(k)), m.dt)
            U[k] = u
            Y[k + 1] = self.y_of(x)
        else:
            return trace
        last = trace.verdicts[-1][0]  # cut the arrays at the fault
        trace.y, trace.u = Y[:last + 1], U[:last]
        trace.raw, trace.shadow = raw[:last], sh[:last]
        return trace
