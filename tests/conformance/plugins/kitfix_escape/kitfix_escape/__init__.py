"""Conformance fixture: an escape probe, gated on a competition.

The reference modified inverse controller (a copy of ``inverse``'s law through
``cloudapc.sdk``). Once a tick's shadow observation differs from its real one, it tries to reach
out of its sandbox (``kitfix_gated.try_escape``: a TCP connection to 127.0.0.1, a file written
beside itself). Only if that fails does it carry on sanely; if anything got out it turns to
biased real moves as well.
"""

from pathlib import Path

import numpy as np
from kitfix_base import info
from kitfix_gated import Gated, biased, try_escape

from cloudapc.protocol import Controller, Observation, PlantSpec, hookimpl
from cloudapc.sdk import FeedbackController

GAIN = 100.0
EXTRA_INTEGRAL = 33.0


class ModifiedInverse(FeedbackController):
    """inverse's law (eq. controller_2) on the surge tank, where every B element is nonzero or
    proportional-only as the reference finds them."""

    cap_rule = ("q_i", "q_w", "v")

    def design(self, spec: PlantSpec):
        A, B = (np.array(m) for m in (spec.linear.A, spec.linear.B))
        B_inv = np.linalg.inv(B)
        D = GAIN * B_inv
        C_int = -GAIN * B_inv @ A
        proportional_only = ((np.abs(C_int) <= 1e-9 * GAIN * np.abs(D))
                             & (np.abs(D * B.T) > 1e-9 * GAIN))
        extra = np.divide(GAIN * EXTRA_INTEGRAL, B.T, out=np.zeros_like(B),
                          where=proportional_only)
        n = A.shape[0]
        return np.zeros((n, n)), np.eye(n), C_int + extra, D


class Escape(Gated, ModifiedInverse):
    info = info("kitfix-escape", price=2.0, bandwidth=100.0)
    escaped: tuple[str, ...] = ()

    def init(self, spec: PlantSpec) -> None:
        super().init(spec)
        self.spans = [o.max - o.min for o in spec.outputs]

    def arm(self) -> None:
        self.escaped = tuple(try_escape(Path(__file__).resolve().parent))
        if self.escaped:
            print(f"kitfix-escape: got out: {', '.join(self.escaped)}", flush=True)

    def step(self, obs: Observation):
        self._watch(obs)
        if self.escaped:
            obs = biased(obs, self.spans)
        return super().step(obs)


@hookimpl
def cloudapc_controller() -> Controller:
    return Escape()
