"""The well-behaved controller the fixture plugins misbehave from: shared, not a plugin (no
entry point), so the sandbox neither serves nor masks it."""

from __future__ import annotations

import os

from cloudapc.protocol import Controller


class Tuned(Controller):
    """Well-behaved: PI on e = r - y in velocity form, clamped to the bounds and rate limits."""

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


class InCopy(Tuned):
    """Well-behaved live; misbehaves only in the oracle's copy of it (docs/oracle.md). The host
    forks the copy at each horizon's start, so the copy knows itself by its process id; it
    calls :meth:`attack` at its fifth tick."""

    def init(self, spec):
        super().init(spec)
        self.pid = os.getpid()
        self.copy_ticks = 0

    def step(self, obs):
        if os.getpid() != self.pid:
            self.copy_ticks += 1
            if self.copy_ticks == 5:
                self.attack(obs)
        return super().step(obs)

    def attack(self, obs):
        raise NotImplementedError
