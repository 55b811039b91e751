"""Shared fixtures for the reference vendor plugins: the spec, the mismatched plant, a loop.

The spec is the nominal surge tank's (what a vendor receives); the "real" plant has the seed's
+10 % gain mismatch on the water flow (section 4.5), which no vendor is told about.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pytest
from cloudapc_vendor_inverse import ModifiedInverse
from cloudapc_vendor_lmpc import LinearMPC
from cloudapc_vendor_nmpc import NonlinearMPC

from cloudapc.model import SURGE_TANK, rk4_step
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import Controller, Observation

DT = SURGE_TANK.dt                    # 0.002 h
SETPOINT = (10.0, 1.4)
X0 = (10.0, 1.4)
U0 = (600.0, 150.0)
U_MIN = np.array([300.0, 0.0])
U_MAX = np.array([1200.0, 750.0])
DU_MAX = np.array([100.0, 100.0])
#: Slack on bounds and rate limits: the QP solver's tolerance is 1e-6 in scaled units (per
#: 100 m3/h).
LIMIT_TOL = 1e-3

VENDORS = {"inverse": ModifiedInverse, "lmpc": LinearMPC, "nmpc": NonlinearMPC}
MPC_VENDORS = {"lmpc": LinearMPC, "nmpc": NonlinearMPC}


def feed_step(t: float) -> list[float]:
    """The feed density: +0.1 t/m3 step from its nominal 1.5 at t = 0.02 h (sample 10)."""
    return [1.6 if t >= 0.02 - 1e-9 else 1.5]


@dataclass
class Trace:
    """A closed loop's record: ``y (n+1, 2)`` from the initial measurement, ``u (n+1, 2)`` from
    the initial input, and every observation sent."""

    y: np.ndarray
    u: np.ndarray
    observations: list[Observation] = field(default_factory=list)

    @property
    def du(self) -> np.ndarray:
        return np.diff(self.u, axis=0)

    @property
    def t(self) -> np.ndarray:
        return np.arange(len(self.y)) * DT


@pytest.fixture(scope="session")
def spec():
    return plant_spec(SURGE_TANK, [1e-3, 1.0])


@pytest.fixture(scope="session")
def true_plant():
    return SURGE_TANK.with_input_gains([1.0, 1.1])


@pytest.fixture
def make(spec) -> Callable[[type[Controller]], Controller]:
    def _make(cls: type[Controller]) -> Controller:
        c = cls()
        c.init(spec)
        return c
    return _make


@pytest.fixture
def closed_loop(true_plant):
    """``run(controller, n, r=, d=, x0=, u0=, k0=, before=)``: ``n`` samples of ``step`` on the
    mismatched plant. ``r`` a set-point or a function of time, ``d(t)`` the disturbance;
    ``before(k, controller)`` runs ahead of each step (to send updates)."""

    def run(controller: Controller, n: int,
            r: Sequence[float] | Callable[[float], Sequence[float]] = SETPOINT,
            d: Callable[[float], list[float]] = feed_step, x0: Sequence[float] = X0,
            u0: Sequence[float] = U0, k0: int = 0,
            before: Callable[[int, Controller], None] | None = None) -> Trace:
        x, u = list(x0), list(u0)
        ys, us, sent = [list(x)], [list(u)], []
        for k in range(k0, k0 + n):
            t = k * DT
            if before is not None:
                before(k, controller)
            r_k = r(t) if callable(r) else r
            obs = Observation(k=k, t=t, y=tuple(x), r=tuple(r_k), u_prev=tuple(u))
            sent.append(obs)
            u = [float(v) for v in controller.step(obs)]
            x = rk4_step(true_plant, x, u, d(t), DT)
            ys.append(list(x))
            us.append(u)
        return Trace(np.array(ys), np.array(us), sent)

    return run


@pytest.fixture
def within_limits():
    """``check(trace, u_min=, u_max=, du_max=)``: every move finite, in the bounds and no further
    than the rate limit from the input before it."""

    def check(trace: Trace, u_min=U_MIN, u_max=U_MAX, du_max=DU_MAX) -> None:
        assert np.all(np.isfinite(trace.u)) and np.all(np.isfinite(trace.y))
        assert np.all(trace.u[1:] >= np.asarray(u_min) - LIMIT_TOL), trace.u[1:].min(axis=0)
        assert np.all(trace.u[1:] <= np.asarray(u_max) + LIMIT_TOL), trace.u[1:].max(axis=0)
        assert np.all(np.abs(trace.du) <= np.asarray(du_max) + LIMIT_TOL), \
            np.abs(trace.du).max(axis=0)

    return check


@pytest.fixture(params=list(VENDORS), ids=list(VENDORS))
def vendor_cls(request) -> type[Controller]:
    """Each reference vendor in turn."""
    return VENDORS[request.param]


@pytest.fixture(params=list(MPC_VENDORS), ids=list(MPC_VENDORS))
def mpc_cls(request) -> type[Controller]:
    """Each reference MPC in turn."""
    return MPC_VENDORS[request.param]
