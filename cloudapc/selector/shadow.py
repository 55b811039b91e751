"""A controller's shadow loop: its closed loop on the selector's copy of the plant model
(DESIGN.md, the loop's steps 2 and 3).

Each sample the controller is handed its shadow observation (the copy's outputs, the shared
set-point, the input the copy last applied) and answers a shadow move; the copy advances with
that move, clamped by the site's safety layer, and the selector scores it. The competition loop,
the predictive selection and the conformance kit all hand a vendor its shadow through these two
functions, so a vendor sees the same shadow wherever it runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from cloudapc.indices import IndexAccumulator
from cloudapc.model import PlantModel, rk4_step
from cloudapc.protocol import Observation


class Clamp(Protocol):
    """What clamps a shadow move: the site's safety layer (``cloudapc.site.SafetyLayer``)."""

    def clamp(self, u: Sequence[float], u_prev: Sequence[float]) -> tuple[list[float], bool]:
        ...


def shadow_observation(k: int, t: float, x: Sequence[float], u: Sequence[float],
                       r: tuple[float, ...], out: Sequence[int]) -> Observation:
    """What a controller's shadow loop sees at sample ``k`` (time ``t``): the copy's state ``x``
    at the output states ``out``, the set-point ``r``, and ``u``, the input the copy applied
    last. (pydantic's validating constructor, in Rust, is quicker than ``model_construct``.)"""
    return Observation(k=k, t=t, y=tuple(x[i] for i in out), r=r, u_prev=tuple(u))


def shadow_move(model: PlantModel, safety: Clamp, acc: IndexAccumulator, x: list[float],
                u: list[float], move: Sequence[float] | None, d: list[float],
                r_next: list[float], bounds: tuple[list[float], list[float]]
                ) -> tuple[list[float], list[float], list[float]]:
    """One sample of a controller's loop on the selector's model: its ``move`` (None: no
    answer, the input is held) clamped by the safety layer (a clamp is a violation), the model
    advanced from ``x`` under ``d``, the index added to ``acc`` (and an output outside its hard
    ``bounds``, from ``cloudapc.model.output_bounds``: its excursion, ``IndexAccumulator.outside``).
    Returns the next state, the input applied and the next outputs."""
    if move is None:
        applied = u
    else:
        applied, clamped = safety.clamp(move, u)
        if clamped:
            acc.violations += 1
    du = [a - b for a, b in zip(applied, u, strict=True)]
    x_next = rk4_step(model, x, applied, d, model.dt)
    y_next = [x_next[i] for i in model.output_states]
    if not all(lo <= v <= hi for v, lo, hi in zip(y_next, *bounds, strict=True)):
        acc.outside(y_next, *bounds)
    acc.add(r_next, y_next, du)
    return x_next, applied, y_next


class ShadowCopy:
    """One controller's copy of the plant in its shadow loop: the copy's state and the input it
    applied last, handed to the controller (:meth:`observation`) and advanced with its answer
    (:meth:`advance`). The competition's shadows, the oracle's replay on the true plant, the
    predictive selection and the kit's bench each hold their copies as these."""

    __slots__ = ("model", "x", "u", "out", "bounds")

    def __init__(self, model: PlantModel, x: Sequence[float], u: Sequence[float],
                 bounds: tuple[list[float], list[float]]) -> None:
        """``bounds``: the outputs' hard bounds (``cloudapc.model.output_bounds``)."""
        self.model = model
        self.x, self.u = list(x), list(u)
        self.out = list(model.output_states)
        self.bounds = bounds

    @property
    def y(self) -> list[float]:
        return [self.x[i] for i in self.out]

    def observation(self, k: int, t: float, r: tuple[float, ...]) -> Observation:
        return shadow_observation(k, t, self.x, self.u, r, self.out)

    def advance(self, move: Sequence[float] | None, d: list[float], r_next: list[float],
                safety: Clamp, acc: IndexAccumulator, model: PlantModel | None = None
                ) -> list[float]:
        """One sample with ``move`` (:func:`shadow_move`; on ``model`` where the selector's
        model has changed since, a calibrated one); the next outputs."""
        self.x, self.u, y = shadow_move(self.model if model is None else model, safety, acc,
                                        self.x, self.u, move, d, r_next, self.bounds)
        return y
