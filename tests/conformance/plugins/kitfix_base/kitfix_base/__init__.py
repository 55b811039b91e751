"""The well-behaved controller every conformance fixture breaks exactly one thing of.

A decoupled PI built on :class:`cloudapc.sdk.FeedbackController` with the site PI's tuning for
the surge tank: two copies of the law (shadow and real), the real one back-initialised from
``obs.u_prev`` at handover, every move clamped to the bounds and rate limits in force, integration
frozen while clamped, ``constraints`` updates applied. Shared by the fixtures, not a plugin (no
entry point), so the sandbox neither serves nor masks it.
"""

from __future__ import annotations

import numpy as np

from cloudapc.protocol import ControllerInfo, PlantSpec
from cloudapc.sdk import FeedbackController, pi_matrix

#: Per plant: PI gains ``K`` and zeros ``a`` of ``K (s + a) / s`` (the site PI's, eq. controller_3)
TUNING: dict[str, tuple[list[float], list[float]]] = {
    "surge-tank": ([84.0, -1505.7], [50.0, 75.0]),
}

VENDOR = "Conformance Fixtures Ltd"


def info(name: str, **kw: object) -> ControllerInfo:
    """The metadata of a fixture: a valid ControllerInfo under ``name``."""
    fields: dict[str, object] = {"version": "0.0.1", "vendor": VENDOR, "price": 1.0,
                                 "bandwidth": 40.0}
    fields.update(kw)
    return ControllerInfo(name=name, **fields)  # type: ignore[arg-type]


class GoodPI(FeedbackController):
    """Passes every check of the kit; a fixture subclasses it and breaks one behaviour."""

    info = info("kitfix-good")
    cap_rule = None
    #: the tuning's gains and zeros are scaled by these (a sluggish fixture lowers them)
    gain_scale = 1.0
    zero_scale = 1.0

    def tuning(self, spec: PlantSpec) -> tuple[np.ndarray, np.ndarray]:
        try:
            K, a = TUNING[spec.plant]
        except KeyError:
            raise ValueError(f"no tuning for plant {spec.plant!r}") from None
        return np.asarray(K) * self.gain_scale, np.asarray(a) * self.zero_scale

    def design(self, spec: PlantSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        K, a = self.tuning(spec)
        return pi_matrix(np.diag(K), np.diag(a))
