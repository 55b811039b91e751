"""Scaled units for vendors, for a site whose process data are confidential (seed 3.1).

"All values made available by the plant (including measurement data, constraints and the plant
model) could simply be scaled." With ``scale_for_vendors = true`` in a scenario, every signal a
vendor hears of is mapped onto its bounds,

    s~ = (s - lo) / (hi - lo)        for states and outputs, inputs and disturbances,

and differences (rate limits, moves between samples) by ``1 / (hi - lo)`` alone. The plant spec is
mapped consistently (:meth:`VendorScaling.of`), so that a vendor's model of the scaled plant is
the scaled plant; observations and constraint updates are scaled on their way out, and every move
is unscaled on its way back, before the platform's safety layer and selector, which keep working
in physical units. Time stays in the plant's time unit. The site's local PI is never scaled.
See ``docs/scaling.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from cloudapc.market.discovery import PluginEntry
from cloudapc.market.isolation import SandboxSettings
from cloudapc.market.sandboxed import SandboxSession
from cloudapc.market.session import Budget, InProcessSession, Session, TickResult
from cloudapc.protocol import (
    ConstraintsUpdate,
    Controller,
    LinearModelSpec,
    NonlinearModelSpec,
    Observation,
    PlantSpec,
    SignalSpec,
    Weights,
)
from cloudapc.wire import Tick

#: The unit every scaled signal carries: a fraction of its range, dimensionless.
SCALED_UNIT = "scaled"

#: A scaled move is clipped to this many ranges before it is unscaled, so that a huge but finite
#: answer stays finite in physical units (the safety layer clamps it to the limits either way).
_FAR = 1e12


@dataclass(frozen=True, slots=True)
class Affine:
    """``s~ = (s - lo) / span`` elementwise; ``lo`` and ``span`` ``(n,)``, every span positive."""

    lo: tuple[float, ...]
    span: tuple[float, ...]

    @classmethod
    def of(cls, kind: str, signals: Sequence[SignalSpec]) -> Affine:
        for s in signals:
            if not (math.isfinite(s.min) and math.isfinite(s.max) and s.max > s.min):
                raise ValueError(f"{kind[:-1]} {s.name!r} has bounds [{s.min}, {s.max}]: scaling "
                                 f"needs finite bounds with max > min; widen them or turn "
                                 f"scale_for_vendors off")
        return cls(tuple(s.min for s in signals), tuple(s.max - s.min for s in signals))

    def scale(self, v: Sequence[float]) -> tuple[float, ...]:
        return tuple((a - lo) / w for a, lo, w in zip(v, self.lo, self.span, strict=True))

    def unscale(self, v: Sequence[float]) -> tuple[float, ...]:
        return tuple(lo + w * a for a, lo, w in zip(v, self.lo, self.span, strict=True))

    def scale_delta(self, dv: Sequence[float]) -> tuple[float, ...]:
        return tuple(a / w for a, w in zip(dv, self.span, strict=True))

    def unscale_delta(self, dv: Sequence[float]) -> tuple[float, ...]:
        return tuple(a * w for a, w in zip(dv, self.span, strict=True))


def _matrix(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in np.atleast_2d(m))


def _similar(M: Sequence[Sequence[float]], left: Affine, right: Affine) -> np.ndarray:
    """``S_left^-1 M S_right``, as elementwise products (so that ``S^-1 I S`` is exactly I)."""
    a = np.array(M, dtype=float).reshape(len(left.span), len(right.span))
    return a * np.array(right.span)[None, :] / np.array(left.span)[:, None] + 0.0  # no -0.0


def _signal(s: SignalSpec, a: Affine, i: int) -> SignalSpec:
    # names kept (vendors address signals by name), units and descriptions not
    return SignalSpec(name=s.name, unit=SCALED_UNIT, nominal=(s.nominal - a.lo[i]) / a.span[i],
                      min=0.0, max=1.0, description="")


def scaled_function(function: str, x: Affine, u: Affine, d: Affine) -> str:
    """The serialised ``f~(x~, u~, d~) = S_x^-1 f(lo_x + S_x x~, lo_u + S_u u~, lo_d + S_d d~)``
    of the serialised ``f``. The physical function is inlined into a new expression graph (not
    called as a named sub-function); the graph's constants still combine the plant's parameters
    with the ranges, so it is not an obfuscation (docs/scaling.md)."""
    f = ca.Function.deserialize(function)
    if not f.is_a("SXFunction"):
        f = f.expand()
    xs, us, ds = (ca.SX.sym(n, len(a.span)) for n, a in (("x", x), ("u", u), ("d", d)))

    def physical(sym: ca.SX, a: Affine) -> ca.SX:
        return ca.DM(a.lo) + ca.DM(a.span) * sym

    xdot = f(physical(xs, x), physical(us, u), physical(ds, d))
    g = ca.Function("f", [xs, us, ds], [xdot / ca.DM(x.span)], ["x", "u", "d"], ["xdot"])
    return str(g.serialize())


@dataclass(frozen=True)
class VendorScaling:
    """The map between a plant's physical units and what vendors see, for one plant spec.

    ``physical`` is the site's spec, ``spec`` what a vendor receives. States, outputs, inputs and
    disturbances map onto their bounds (``x``, ``y``, ``u``, ``d``); outputs share their states'
    bounds, so ``y~ = x~[output_states]`` holds as ``y = x[output_states]`` does.
    """

    physical: PlantSpec
    spec: PlantSpec
    x: Affine
    y: Affine
    u: Affine
    d: Affine

    @classmethod
    def of(cls, spec: PlantSpec) -> VendorScaling:
        """The scaling of ``spec``; ValueError for a signal without a finite, positive range."""
        x, y = Affine.of("states", spec.states), Affine.of("outputs", spec.outputs)
        u, d = Affine.of("inputs", spec.inputs), Affine.of("disturbances", spec.disturbances)
        for j, i in enumerate(spec.output_states):
            if (y.lo[j], y.span[j]) != (x.lo[i], x.span[i]):
                raise ValueError(f"output {spec.outputs[j].name!r} has other bounds than the "
                                 f"state it measures: the scaled outputs would not be states")
        lin = spec.linear
        w = spec.weights
        scaled = PlantSpec(
            protocol_version=spec.protocol_version,
            plant=spec.plant,
            title="",
            time_unit=spec.time_unit,
            dt=spec.dt,
            states=tuple(_signal(s, x, i) for i, s in enumerate(spec.states)),
            inputs=tuple(_signal(s, u, i) for i, s in enumerate(spec.inputs)),
            outputs=tuple(_signal(s, y, i) for i, s in enumerate(spec.outputs)),
            disturbances=tuple(_signal(s, d, i) for i, s in enumerate(spec.disturbances)),
            output_states=spec.output_states,
            parameters=(),  # physical constants: the model function embeds what it needs
            rate_limits=u.scale_delta(spec.rate_limits),
            min_bandwidth=spec.min_bandwidth,
            # the index sum W_e (r - y)^2 + W_u du^2 is unchanged: W~ = S W S
            weights=Weights(W_e=tuple(v * s * s for v, s in zip(w.W_e, y.span, strict=True)),
                            W_u=tuple(v * s * s for v, s in zip(w.W_u, u.span, strict=True)),
                            price=w.price),
            linear=LinearModelSpec(
                A=_matrix(_similar(lin.A, x, x)), B=_matrix(_similar(lin.B, x, u)),
                G_d=_matrix(_similar(lin.G_d, x, d)), C=_matrix(_similar(lin.C, y, x)),
                D=_matrix(_similar(lin.D, y, u)),
                x0=x.scale(lin.x0), u0=u.scale(lin.u0), d0=d.scale(lin.d0)),
            nonlinear=NonlinearModelSpec(
                format=spec.nonlinear.format, inputs=spec.nonlinear.inputs,
                outputs=spec.nonlinear.outputs,
                function=scaled_function(spec.nonlinear.function, x, u, d)),
        )
        return cls(physical=spec, spec=scaled, x=x, y=y, u=u, d=d)

    # -- the site to a vendor ---------------------------------------------------------------
    def vendor_spec(self, spec: PlantSpec) -> PlantSpec:
        """What a vendor receives for the site's ``spec`` (the one this scaling was made for)."""
        if spec is not self.physical and spec != self.physical:
            raise ValueError(f"this scaling was made for another spec than the {spec.plant!r} "
                             f"one handed to the session")
        return self.spec

    def observation(self, obs: Observation) -> Observation:
        """``y``, ``r`` and ``u_prev`` scaled; ``k`` and ``t`` as they are."""
        return Observation.model_construct(k=obs.k, t=obs.t, y=self.y.scale(obs.y),
                                           r=self.y.scale(obs.r), u_prev=self.u.scale(obs.u_prev))

    def tick(self, tick: Tick) -> Tick:
        shadow = None if tick.shadow is None else self.observation(tick.shadow)
        return Tick.model_construct(k=tick.k, shadow=shadow, real=self.observation(tick.real),
                                    mode=tick.mode)

    def constraints(self, update: ConstraintsUpdate) -> ConstraintsUpdate:
        return ConstraintsUpdate(u_min=self.u.scale(update.u_min),
                                 u_max=self.u.scale(update.u_max),
                                 du_max=self.u.scale_delta(update.du_max))

    # -- a vendor to the site ---------------------------------------------------------------
    def move(self, u: Sequence[float]) -> list[float]:
        """A vendor's scaled move in physical units."""
        return list(self.u.unscale([min(max(v, -_FAR), _FAR) for v in u]))

    def result(self, res: TickResult) -> TickResult:
        """A tick's answer with its moves unscaled; a verdict passes as it is."""
        if res.verdict is not None:
            return res
        return TickResult(None if res.shadow_u is None else self.move(res.shadow_u),
                          None if res.u is None else self.move(res.u), cpu_ns=res.cpu_ns)

    # -- back, for checks and tests ---------------------------------------------------------
    def site_observation(self, obs: Observation) -> Observation:
        """The physical observation a scaled one stands for (the inverse of :meth:`observation`)."""
        return Observation(k=obs.k, t=obs.t, y=self.y.unscale(obs.y), r=self.y.unscale(obs.r),
                           u_prev=self.u.unscale(obs.u_prev))

    def site_constraints(self, update: ConstraintsUpdate) -> ConstraintsUpdate:
        return ConstraintsUpdate(u_min=self.u.unscale(update.u_min),
                                 u_max=self.u.unscale(update.u_max),
                                 du_max=self.u.unscale_delta(update.du_max))

    def vendor_move(self, u: Sequence[float]) -> list[float]:
        """A physical move in scaled units (the inverse of :meth:`move`)."""
        return list(self.u.scale(u))


class ScaledSession(Session):
    """Mixed in ahead of a session class: its controller hears scaled units only.

    A mixin rather than a wrapper around a session, so that the runtime still sees the
    session it hosts (a :class:`SandboxSession` gets its tick deadline and its logs recorded).
    """

    scaling: VendorScaling

    # super() is the hosting session class this is mixed into, never the abstract Session
    def submit(self, tick: Tick, budget: Budget) -> None:
        super().submit(self.scaling.tick(tick), budget)  # type: ignore[safe-super]

    def collect(self) -> TickResult:
        return self.scaling.result(super().collect())  # type: ignore[safe-super]

    def constraints(self, update: ConstraintsUpdate, budget: Budget) -> str | None:
        return super().constraints(  # type: ignore[safe-super]
            self.scaling.constraints(update), budget)


class ScaledSandboxSession(ScaledSession, SandboxSession):
    """A sandboxed vendor that sees scaled units."""

    def __init__(self, scaling: VendorScaling, plugin: PluginEntry, n_u: int,
                 settings: SandboxSettings) -> None:
        SandboxSession.__init__(self, plugin, n_u, settings)
        self.scaling = scaling

    def launch(self, spec: PlantSpec) -> None:
        super().launch(self.scaling.vendor_spec(spec))


class ScaledInProcessSession(ScaledSession, InProcessSession):
    """A vendor in process (``--in-process``, tests) that sees scaled units."""

    def __init__(self, scaling: VendorScaling, name: str,
                 make: type[Controller] | PluginEntry | Controller, n_u: int,
                 hosting: str = "in-process") -> None:
        InProcessSession.__init__(self, name, make, n_u, hosting)
        self.scaling = scaling

    def start(self, spec: PlantSpec) -> None:
        super().start(self.scaling.vendor_spec(spec))


__all__ = [
    "SCALED_UNIT", "Affine", "ScaledInProcessSession", "ScaledSandboxSession", "ScaledSession",
    "VendorScaling", "scaled_function",
]
