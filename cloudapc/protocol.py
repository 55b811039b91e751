"""The controller protocol: what a vendor's controller learns of the plant and how it is called.

Everything a vendor learns about the plant crosses through the messages of this module, and
nothing else does. A vendor writes a subclass of :class:`Controller`, exposes it through the
pluggy hook :func:`ControllerHooks.cloudapc_controller` and registers the module under the
entry-point group ``cloudapc.controllers``. See ``docs/protocol.md``.

Time is in the plant's time unit (hours for the surge tank); every vector is ordered as the
plant spec's signal lists.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import ClassVar

import pluggy
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

PROTOCOL_VERSION = "1.0"
ENTRY_POINT_GROUP = "cloudapc.controllers"

hookspec = pluggy.HookspecMarker("cloudapc")
hookimpl = pluggy.HookimplMarker("cloudapc")

Vector = tuple[float, ...]
Matrix = tuple[tuple[float, ...], ...]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SignalSpec(_Message):
    """A named signal with unit, nominal value and bounds ``[min, max]``."""

    name: str
    unit: str
    nominal: float
    min: float
    max: float
    description: str = ""


class ParameterSpec(_Message):
    """A constant of the plant equations."""

    name: str
    unit: str
    value: float
    description: str = ""


class LinearModelSpec(_Message):
    """Continuous linearisation at ``(x0, u0, d0)``:
    ``dx' = A dx + B du + G_d dd``, ``dy = C dx + D du``."""

    A: Matrix
    B: Matrix
    G_d: Matrix
    C: Matrix
    D: Matrix
    x0: Vector
    u0: Vector
    d0: Vector


class NonlinearModelSpec(_Message):
    """The plant's right-hand side ``xdot = f(x, u, d)`` in a form a vendor can evaluate.

    ``format = "casadi-serialized"``: ``function`` is the text of ``casadi.Function.serialize()``;
    ``casadi.Function.deserialize(function)`` gives back ``f(x, u, d) -> xdot``, the very function
    the selector integrates (without the plant's unknown input-gain mismatch).
    """

    format: str = "casadi-serialized"
    function: str
    inputs: tuple[str, ...] = ("x", "u", "d")
    outputs: tuple[str, ...] = ("xdot",)


class Weights(_Message):
    """The selector's performance weights (eqs. min sse and min sse_du): ``W_e`` on the output
    error, ``W_u`` on the move, both diagonal, and the weight on the price term."""

    W_e: Vector
    W_u: Vector
    price: float = 0.0


class PlantSpec(_Message):
    """What a vendor receives at ``init``. The disturbance's value is never sent (seed 4.5)."""

    protocol_version: str = PROTOCOL_VERSION
    plant: str
    title: str = ""
    time_unit: str
    dt: float = Field(gt=0, description="sample time, in time_unit")
    states: tuple[SignalSpec, ...]
    inputs: tuple[SignalSpec, ...]
    outputs: tuple[SignalSpec, ...]
    disturbances: tuple[SignalSpec, ...]
    output_states: tuple[int, ...]
    parameters: tuple[ParameterSpec, ...] = ()
    rate_limits: Vector = Field(description="largest change of each input between two samples")
    min_bandwidth: float = Field(default=0.0, ge=0, allow_inf_nan=False,
                                 description="slowest closed loop the plant accepts, rad per "
                                             "time unit (seed 3.6); 0: none")
    weights: Weights
    linear: LinearModelSpec
    nonlinear: NonlinearModelSpec


def _finite(v: Vector) -> Vector:
    if not all(math.isfinite(x) for x in v):
        raise ValueError("every value must be finite")
    return v


class Observation(_Message):
    """One sample as a controller sees it.

    ``y`` is the measured output at sample ``k``, ``r`` the set-point, ``u_prev`` the input that
    was applied over the last sample (after any clamping by the platform). For ``shadow_step`` the
    three belong to the vendor's own shadow loop on the selector's model; otherwise to the real
    plant.
    """

    k: int = Field(ge=0)
    t: float
    y: Vector
    r: Vector
    u_prev: Vector


class ConstraintsUpdate(_Message):
    """New MV bounds and rate limits, in force from the next move."""

    u_min: Vector
    u_max: Vector
    du_max: Vector

    _check = field_validator("u_min", "u_max", "du_max")(_finite)

    @field_validator("du_max")
    @classmethod
    def _positive(cls, v: Vector) -> Vector:
        if not all(x > 0 for x in v):
            raise ValueError("rate limits must be positive; to freeze an input set u_min = u_max")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> ConstraintsUpdate:
        if not len(self.u_min) == len(self.u_max) == len(self.du_max):
            raise ValueError("u_min, u_max and du_max need one value per input each")
        if any(lo > hi for lo, hi in zip(self.u_min, self.u_max, strict=True)):
            raise ValueError("every u_min must be at most its u_max")
        return self


class ControllerInfo(_Message):
    """A controller's metadata. ``price`` is per hour in control; ``bandwidth`` in rad per time
    unit, the closed-loop bandwidth the vendor designed for."""

    name: str
    version: str
    vendor: str
    price: float = Field(default=0.0, ge=0, allow_inf_nan=False)
    currency: str = "USD"
    bandwidth: float = Field(default=0.0, ge=0, allow_inf_nan=False)
    protocol_version: str = PROTOCOL_VERSION


class Controller(ABC):
    """The vendor-facing base class. One instance serves one plant for one run.

    The platform calls, at every sample ``k``: ``shadow_step`` with the vendor's shadow loop, and
    with the real plant either ``observe`` (while another controller is active) or ``step``
    (while this one is). ``handover`` comes once, right before the first real ``step`` after
    control passes to this controller; the move of that step must continue bumplessly from
    ``obs.u_prev``. Moves outside ``[u_min, u_max]`` or further than ``du_max`` from ``u_prev``
    are clamped and count as violations.
    """

    info: ClassVar[ControllerInfo]

    @abstractmethod
    def init(self, spec: PlantSpec) -> None:
        """Receive the plant spec; build models, observers and solvers here, once."""

    @abstractmethod
    def shadow_step(self, obs: Observation) -> Sequence[float]:
        """A move for the vendor's own shadow loop on the selector's plant model."""

    @abstractmethod
    def step(self, obs: Observation) -> Sequence[float]:
        """A move for the real plant, while this controller is active."""

    def observe(self, obs: Observation) -> None:  # noqa: B027 - optional verb
        """The real measurement and applied input while another controller is active."""

    def handover(self, obs: Observation) -> None:  # noqa: B027 - optional verb
        """Control passes to this controller; prepare to continue from ``obs.u_prev``."""

    def constraints(self, update: ConstraintsUpdate) -> None:  # noqa: B027 - optional verb
        """The platform changed the MV bounds or rate limits."""


class ControllerHooks:
    """The pluggy hook specification a controller plugin implements."""

    @hookspec
    def cloudapc_controller(self) -> Controller:  # type: ignore[empty-body]
        """Return a new, not yet initialised controller instance."""


__all__ = [
    "ENTRY_POINT_GROUP", "PROTOCOL_VERSION", "ConstraintsUpdate", "Controller", "ControllerHooks",
    "ControllerInfo", "LinearModelSpec", "NonlinearModelSpec", "Observation",
    "ParameterSpec", "PlantSpec", "SignalSpec", "Weights", "hookimpl", "hookspec",
]
