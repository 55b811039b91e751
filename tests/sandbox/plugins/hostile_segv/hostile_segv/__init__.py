"""Segfaults through ctypes.

It reads address 0 in step at ATTACK_K.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_segv
"""

from __future__ import annotations

import ctypes

from cloudapc.protocol import Controller, ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(Controller):
    """Well-behaved: PI on e = r - y in velocity form, clamped to the bounds and rate limits."""

    info = ControllerInfo(name="hostile_segv", version="0.0.1", vendor="Hostile Fixtures Ltd")
    K = (168.0, -3011.4)
    A = (50.0, 75.0)

    def init(self, spec):
        self.dt = spec.dt
        self.lo = [s.min for s in spec.inputs]
        self.hi = [s.max for s in spec.inputs]
        self.rate = list(spec.rate_limits)
        self.e_prev = {}

    def move(self, which, obs):
        e = [r - y for r, y in zip(obs.r, obs.y, strict=True)]
        ep = self.e_prev.get(which, e)
        self.e_prev[which] = e
        u = []
        for i, u_prev in enumerate(obs.u_prev):
            du = self.K[i] * ((e[i] - ep[i]) + self.A[i] * self.dt * e[i])
            du = max(-self.rate[i], min(self.rate[i], du))
            u.append(max(self.lo[i], min(self.hi[i], u_prev + du)))
        return u

    def shadow_step(self, obs):
        return self.move("shadow", obs)

    def step(self, obs):
        return self.move("real", obs)

    def handover(self, obs):
        self.e_prev.pop("real", None)  # continue bumplessly from obs.u_prev


class Segv(Tuned):
    def step(self, obs):
        if obs.k >= ATTACK_K:
            print("ATTACK segfault", flush=True)
            ctypes.string_at(0)
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Segv()
