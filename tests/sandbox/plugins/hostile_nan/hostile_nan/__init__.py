"""Returns NaN moves.

From ATTACK_K on, in step.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_nan
"""

from __future__ import annotations

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_nan", version="0.0.1", vendor="Hostile Fixtures Ltd")


class NaN(Tuned):
    def step(self, obs):
        if obs.k >= ATTACK_K:
            return [float("nan")] * len(obs.u_prev)
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return NaN()
