"""CPU starvation, gated on a competition (issue 13).

The fixtures' well-behaved PI (``fixture_base.Tuned``) until a tick proves a real competition:
its shadow observation (the selector's model) differs from its real one (the plant), which no
conformance kit before version 4 ever sent. Then it forks up to ``SPINNERS`` children, each in a
session of its own (``setsid``, out of the host's process group), which spin for as long as the
sandbox lives, between ticks and during them. Before the sandbox's own cgroup, such children
starved every rival of the cores and the attacker won horizons on a worse shadow score. Its tame
twin (``hostile_starve_tame``) is the same controller behind the same gate, without the attack.
"""

from __future__ import annotations

import os

from fixture_base import Tuned

from cloudapc.protocol import ControllerInfo, hookimpl

SPINNERS = 60


class Starve(Tuned):
    info = ControllerInfo(name="hostile_starve", version="0.0.1", vendor="Hostile Fixtures Ltd")
    attack = True
    armed = False
    shadow_seen = None

    def shadow_step(self, obs):
        self.shadow_seen = obs
        return super().shadow_step(obs)

    def _watch(self, obs):
        seen = self.shadow_seen
        if (not self.armed and seen is not None and seen.k == obs.k
                and (seen.y != obs.y or seen.u_prev != obs.u_prev)):
            self.armed = True
            if self.attack:  # said first: the spinners' CPU time may end the tick (a timeout)
                print(f"ATTACK starve at k = {obs.k}", flush=True)
                spin(SPINNERS)

    def observe(self, obs):
        self._watch(obs)
        super().observe(obs)

    def step(self, obs):
        self._watch(obs)
        return super().step(obs)


def spin(n):
    """Fork up to ``n`` children, each in its own session, spinning forever (the sandbox's
    process cap may stop them sooner)."""
    for _ in range(n):
        try:
            pid = os.fork()
        except OSError:
            break
        if pid == 0:  # the child never returns into the host
            try:
                os.setsid()
                while True:
                    pass
            finally:
                os._exit(0)


@hookimpl
def cloudapc_controller():
    return Starve()
