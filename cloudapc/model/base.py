"""The plant-model interface: named signals with units, nominal point, bounds and the equations.

A plant's right-hand side ``xdot = f(x, u, d)`` is written once, as a Python function over
sequences of scalars. It runs unchanged on Python floats (the fast simulation path) and on CasADi
symbols (linearisation, the serialised model handed to vendors, nonlinear MPC), so every consumer
derives from the same source.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

#: ``equations(x, u, d, p) -> xdot``: sequences in, a list out; must work on floats and CasADi SX.
Equations = Callable[[Sequence[Any], Sequence[Any], Sequence[Any], dict[str, float]], list[Any]]


@dataclass(frozen=True, slots=True)
class Signal:
    """One named signal of a plant, with its unit, nominal (equilibrium) value and bounds."""

    name: str
    unit: str
    nominal: float
    lo: float
    hi: float
    description: str = ""

    def __post_init__(self) -> None:
        if not (self.lo <= self.nominal <= self.hi):
            raise ValueError(
                f"signal {self.name!r}: nominal {self.nominal} lies outside [{self.lo}, {self.hi}]"
            )


@dataclass(frozen=True, slots=True)
class Parameter:
    """A constant of the plant equations (the surge tank's outflow q_o, say)."""

    name: str
    unit: str
    value: float
    description: str = ""


@dataclass(frozen=True)
class LinearModel:
    """Continuous-time linearisation ``dx = A dx + B du + G_d dd``, ``dy = C dx + D du``.

    All deviations are from the operating point ``(x0, u0, d0)``; shapes are ``A (n_x, n_x)``,
    ``B (n_x, n_u)``, ``G_d (n_x, n_d)``, ``C (n_y, n_x)``, ``D (n_y, n_u)``.
    """

    A: np.ndarray
    B: np.ndarray
    G_d: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    d0: np.ndarray


@dataclass(frozen=True)
class PlantModel:
    """A plant as the platform and the vendors see it.

    ``dt`` is the site's sample time in the plant's time unit (hours for the surge tank), and
    ``rate_limits`` the largest change of each input between two samples. Outputs are measured
    states, ``y = x[output_states]``.
    """

    name: str
    title: str
    time_unit: str
    states: tuple[Signal, ...]
    inputs: tuple[Signal, ...]
    disturbances: tuple[Signal, ...]
    output_states: tuple[int, ...]
    rate_limits: tuple[float, ...]
    dt: float
    equations: Equations
    parameters: tuple[Parameter, ...] = ()
    input_gains: tuple[float, ...] | None = field(default=None)
    #: the slowest closed loop the plant accepts, in rad per time unit (seed 3.6); 0: no minimum
    min_bandwidth: float = 0.0
    #: the inputs whose gain on the real plant is uncertain: the selector may calibrate them
    #: from plant data (docs/calibration.md)
    uncertain_gains: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if len(self.rate_limits) != self.n_u:
            raise ValueError(f"plant {self.name!r}: one rate limit per input is needed")
        if any(not (r > 0) for r in self.rate_limits):
            raise ValueError(f"plant {self.name!r}: rate limits must be positive")
        if not (self.dt > 0):
            raise ValueError(f"plant {self.name!r}: the sample time must be positive")
        if any(not (0 <= i < self.n_x) for i in self.output_states):
            raise ValueError(f"plant {self.name!r}: output_states must index states")
        if any(not (0 <= j < self.n_u) for j in self.uncertain_gains):
            raise ValueError(f"plant {self.name!r}: uncertain_gains must index inputs")
        if self.input_gains is not None and len(self.input_gains) != self.n_u:
            raise ValueError(f"plant {self.name!r}: one input gain per input is needed")
        # built once for the equations (four calls a sample for each simulated plant)
        object.__setattr__(self, "_params", {p.name: p.value for p in self.parameters})
        xdot = self._rhs(self.x_nominal.tolist(), self.u_nominal.tolist(), self.d_nominal.tolist())
        if self.input_gains is None and max(abs(v) for v in xdot) > 1e-9:
            raise ValueError(f"plant {self.name!r}: the nominal point is not an equilibrium")

    # -- sizes and named signals -------------------------------------------------------------
    @property
    def n_x(self) -> int:
        return len(self.states)

    @property
    def n_u(self) -> int:
        return len(self.inputs)

    @property
    def n_d(self) -> int:
        return len(self.disturbances)

    @property
    def n_y(self) -> int:
        return len(self.output_states)

    @property
    def outputs(self) -> tuple[Signal, ...]:
        return tuple(self.states[i] for i in self.output_states)

    @property
    def x_nominal(self) -> np.ndarray:
        return np.array([s.nominal for s in self.states])

    @property
    def u_nominal(self) -> np.ndarray:
        return np.array([s.nominal for s in self.inputs])

    @property
    def d_nominal(self) -> np.ndarray:
        return np.array([s.nominal for s in self.disturbances])

    @property
    def d_min(self) -> np.ndarray:
        return np.array([s.lo for s in self.disturbances])

    @property
    def d_max(self) -> np.ndarray:
        return np.array([s.hi for s in self.disturbances])

    @property
    def u_min(self) -> np.ndarray:
        return np.array([s.lo for s in self.inputs])

    @property
    def u_max(self) -> np.ndarray:
        return np.array([s.hi for s in self.inputs])

    @property
    def du_max(self) -> np.ndarray:
        return np.array(self.rate_limits, dtype=float)

    @property
    def param_values(self) -> dict[str, float]:
        return {p.name: p.value for p in self.parameters}

    def index(self, kind: str, name: str) -> int:
        """Position of the signal ``name`` among ``kind``: states, inputs, outputs, disturbances."""
        signals: tuple[Signal, ...] = getattr(self, kind)
        for i, s in enumerate(signals):
            if s.name == name:
                return i
        known = ", ".join(s.name for s in signals)
        raise ValueError(f"plant {self.name!r} has no {kind[:-1]} {name!r}; it has {known}")

    def all_measured(self) -> bool:
        """True when every state is measured, so a state can be set from a measurement."""
        return sorted(self.output_states) == list(range(self.n_x))

    # -- the equations -----------------------------------------------------------------------
    def _rhs(self, x: Sequence[Any], u: Sequence[Any], d: Sequence[Any]) -> list[Any]:
        """Fast path: floats (or CasADi symbols) in, the same out, no checks."""
        if self.input_gains is not None:
            u = [g * ui for g, ui in zip(self.input_gains, u, strict=True)]
        return self.equations(x, u, d, self._params)  # type: ignore[attr-defined]

    def rhs(self, x: Sequence[float], u: Sequence[float], d: Sequence[float]) -> np.ndarray:
        """``xdot = f(x, u, d)`` in state units per time unit; checks shapes and finiteness."""
        xa, ua, da = (self._vector(v, n, what) for v, n, what in
                      ((x, self.n_x, "x"), (u, self.n_u, "u"), (d, self.n_d, "d")))
        return np.array(self._rhs(xa.tolist(), ua.tolist(), da.tolist()))

    def _vector(self, v: Sequence[float] | np.ndarray, n: int, what: str) -> np.ndarray:
        a = np.asarray(v, dtype=float).reshape(-1)
        if a.shape != (n,):
            raise ValueError(f"plant {self.name!r}: {what} needs {n} values, got {a.size}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"plant {self.name!r}: {what} holds a non-finite value")
        return a

    @cached_property
    def casadi_rhs(self) -> ca.Function:
        """The right-hand side as a CasADi function ``f(x, u, d) -> xdot``, input gains included."""
        x = ca.SX.sym("x", self.n_x)
        u = ca.SX.sym("u", self.n_u)
        d = ca.SX.sym("d", self.n_d)
        xs = [x[i] for i in range(self.n_x)]
        us = [u[i] for i in range(self.n_u)]
        ds = [d[i] for i in range(self.n_d)]
        xdot = ca.vertcat(*self._rhs(xs, us, ds))
        return ca.Function("f", [x, u, d], [xdot], ["x", "u", "d"], ["xdot"])

    def linearise(
        self,
        x0: Sequence[float] | None = None,
        u0: Sequence[float] | None = None,
        d0: Sequence[float] | None = None,
    ) -> LinearModel:
        """First-order Taylor model (eq. lin_model) at an operating point (default: nominal)."""
        xs = self._vector(self.x_nominal if x0 is None else x0, self.n_x, "x0")
        us = self._vector(self.u_nominal if u0 is None else u0, self.n_u, "u0")
        ds = self._vector(self.d_nominal if d0 is None else d0, self.n_d, "d0")
        f = self.casadi_rhs
        x, u, d = (ca.SX.sym(n, m) for n, m in (("x", self.n_x), ("u", self.n_u), ("d", self.n_d)))
        out = f(x, u, d)
        jac = ca.Function("linearisation", [x, u, d],
                          [ca.jacobian(out, x), ca.jacobian(out, u), ca.jacobian(out, d)])
        A, B, G = (np.array(m, dtype=float) for m in jac(xs, us, ds))
        C = np.zeros((self.n_y, self.n_x))
        for row, i in enumerate(self.output_states):
            C[row, i] = 1.0
        return LinearModel(A=A, B=B, G_d=G, C=C, D=np.zeros((self.n_y, self.n_u)),
                           x0=xs, u0=us, d0=ds)

    def with_input_gains(self, gains: Sequence[float]) -> PlantModel:
        """The same plant with its inputs multiplied by ``gains``: plant/model mismatch."""
        g = tuple(float(v) for v in gains)
        if len(g) != self.n_u or not all(math.isfinite(v) and v > 0 for v in g):
            raise ValueError(
                f"plant {self.name!r}: input gains must be {self.n_u} positive numbers")
        return dataclasses.replace(self, input_gains=g)


def output_bounds(model: PlantModel) -> tuple[list[float], list[float]]:
    """Every output's hard bounds, ``(lo, hi)``: computed once, checked every sample."""
    return [s.lo for s in model.outputs], [s.hi for s in model.outputs]
