"""What the market tests share: the source of a sane fixture plugin, written into the wheels
that tests/market builds by hand or with pip (one template, so that every such plugin is the
same controller except for what a test changes)."""

from __future__ import annotations

HOLD = '''
import os, sys
from cloudapc.protocol import Controller, ControllerInfo, hookimpl


class Hold(Controller):
    """Holds the inputs where they are: sane, and inside every limit."""

    info = ControllerInfo(name={name!r}, version="0.0.1", vendor={vendor!r}, price={price},
                          bandwidth=10.0)

    def init(self, spec):
        pass

    def shadow_step(self, obs):
        return obs.u_prev

    def step(self, obs):
        return obs.u_prev

{extra}

@hookimpl
def cloudapc_controller():
    return Hold()
'''


def hold_source(name: str, vendor: str = "Store Ltd", price: float = 0.0, extra: str = ""
                ) -> str:
    """A plugin module whose controller holds the inputs where they are: entry point and
    ``ControllerInfo.name`` ``name``; ``extra``: more module code (an attack)."""
    return HOLD.format(name=name, vendor=vendor, price=price, extra=extra)
