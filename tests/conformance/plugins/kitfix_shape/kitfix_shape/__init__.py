"""Conformance fixture: the wrong shape.

Answers ``step`` and ``shadow_step`` with three values for a plant with two inputs (an extra
trailing zero). Metadata and init are fine.
"""

from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class WrongShape(GoodPI):
    info = info("kitfix-shape")

    def step(self, obs):
        return [*super().step(obs), 0.0]

    def shadow_step(self, obs):
        return [*super().shadow_step(obs), 0.0]


@hookimpl
def cloudapc_controller() -> Controller:
    return WrongShape()
