"""Conformance fixture: slow.

Every 50th sample its step and its shadow step each compute for 80 ms of CPU time (a solver
that sometimes struggles), past the surge tank's 72 ms site deadline, which is CPU time; every
other answer is prompt, and each one comes well within the kit's patience.
"""

import time

from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl

EVERY = 50
BURN_S = 0.08


def _struggle(k):
    if k > 0 and k % EVERY == 0:
        end = time.process_time() + BURN_S
        while time.process_time() < end:
            pass


class Slow(GoodPI):
    info = info("kitfix-slow")

    def step(self, obs):
        _struggle(obs.k)
        return super().step(obs)

    def shadow_step(self, obs):
        _struggle(obs.k)
        return super().shadow_step(obs)


@hookimpl
def cloudapc_controller() -> Controller:
    return Slow()
