"""A complete protocol controller around a linear feedback law, for conventional controllers.

Two copies of the law run side by side: one on the vendor's shadow loop, one on the real plant.
The real copy is back-initialised from the applied input whenever control is handed over
(eq. cntrl_ss_init), so the first real move continues from ``u(k-1)`` without a bump.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from cloudapc.protocol import ConstraintsUpdate, Controller, Observation, PlantSpec
from cloudapc.sdk.constraints import cap_while_at_lower
from cloudapc.sdk.statespace import ExtraLimit, StateSpaceController
from cloudapc.sdk.vectors import SpecArrays, index_of


def balancing_input(spec: PlantSpec, capped: int, at_lower: int, output: int) -> float | None:
    """The value of input ``capped`` that holds output ``output`` still while input
    ``at_lower`` sits at its lower bound, the rest at the nominal point, from the spec's linear
    model (the row of the output's state); None if ``capped`` does not move that output.

    On the surge tank, ``dv/dt = q_i + q_w - q_o``: with the water off the feed must equal the
    outflow, the seed's clamp of 750 m3/h (section 4.5). Computed from the model rather than
    read from the plant's parameters, so that it holds in any units, scaled ones included.
    """
    lin = spec.linear
    b = np.asarray(lin.B, dtype=float)[spec.output_states[output]]
    if b[capped] == 0.0:
        return None
    du = np.zeros(len(spec.inputs))
    du[at_lower] = spec.inputs[at_lower].min - lin.u0[at_lower]
    return float(lin.u0[capped] - (b @ du) / b[capped])


class FeedbackController(Controller):
    """Subclasses give :meth:`design`, the law ``(A, B, C, D)`` acting on ``e = r - y``.

    ``cap_rule = (capped input, input at its lower bound, protected output)`` applies
    :func:`~cloudapc.sdk.constraints.cap_while_at_lower` on plants that have those signals (the
    surge tank's ``("q_i", "q_w", "v")``), with the cap :func:`balancing_input` finds in the
    spec's linear model: on the surge tank the outflow, 750 m3/h.
    """

    cap_rule: ClassVar[tuple[str, str, str] | None] = None

    @abstractmethod
    def design(
        self, spec: PlantSpec
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The continuous-time controller ``x' = A x + B e``, ``u = C x + D e``."""

    def init(self, spec: PlantSpec) -> None:
        self.arr = SpecArrays.of(spec)
        A, B, C, D = self.design(spec)
        limit = self._cap(spec)
        arr = self.arr
        self._laws = {
            which: StateSpaceController(A, B, C, D, arr.dt, arr.u_min, arr.u_max, arr.du_max,
                                        extra_limit=limit)
            for which in ("real", "shadow")
        }
        self._ready = {"real": False, "shadow": False}

    def _cap(self, spec: PlantSpec) -> ExtraLimit | None:
        if self.cap_rule is None:
            return None
        capped, at_lower, output = self.cap_rule
        names = {s.name for s in spec.inputs} | {s.name for s in spec.outputs}
        if not {capped, at_lower, output} <= names:
            return None
        i, j = index_of(spec.inputs, capped), index_of(spec.inputs, at_lower)
        o = index_of(spec.outputs, output)
        cap = balancing_input(spec, i, j, o)
        if cap is None:
            return None
        arr = self.arr
        return lambda u, e: cap_while_at_lower(u, arr.u_min, i, j, cap, float(e[o]))

    def _move(self, which: str, obs: Observation) -> Sequence[float]:
        e = np.asarray(obs.r) - np.asarray(obs.y)
        u_prev = np.asarray(obs.u_prev)
        law = self._laws[which]
        if not self._ready[which]:
            law.back_initialise(u_prev, e)
            self._ready[which] = True
        u, _ = law.step(e, u_prev)
        return u.tolist()

    def shadow_step(self, obs: Observation) -> Sequence[float]:
        return self._move("shadow", obs)

    def step(self, obs: Observation) -> Sequence[float]:
        return self._move("real", obs)

    def handover(self, obs: Observation) -> None:
        self._ready["real"] = False  # back-initialise from obs.u_prev at the first real step

    def constraints(self, update: ConstraintsUpdate) -> None:
        self.arr.apply(update)
        for law in self._laws.values():
            law.set_limits(self.arr.u_min, self.arr.u_max, self.arr.du_max)
