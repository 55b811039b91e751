"""Says Ready twice at start: in init, before the host's own Ready, it writes two on the host's
wire in one write. Exactly one Welcome then one Ready may come at start: it is refused.

Otherwise the fixtures' velocity-form PI. Provenance: cloudapc-fixture-source:hostile_ready
"""

from __future__ import annotations

import os

from fixture_base import Tuned as TunedBase
from fixture_base.wire import wire_fd

from cloudapc.protocol import ControllerInfo, hookimpl
from cloudapc.wire import Ready, encode


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_ready", version="0.0.1", vendor="Hostile Fixtures Ltd")


class TwiceReady(Tuned):
    def init(self, spec):
        super().init(spec)
        os.write(wire_fd(), encode(Ready()) * 2)
        print("READY written twice at init", flush=True)


@hookimpl
def cloudapc_controller():
    return TwiceReady()
