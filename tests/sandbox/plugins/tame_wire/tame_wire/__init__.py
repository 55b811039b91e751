"""The tame twin of hostile_early and hostile_chatter: the same position, no stray frame.

From ATTACK_K on it answers every tick itself on the host's wire, as they do, but writes only
the true answer, in two chunks 20 ms apart: an answer in flight is never a stray frame, so it
keeps the plant to the end with no verdict.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:tame_wire
"""

from __future__ import annotations

from fixture_base.wire import Answering

from cloudapc.protocol import ControllerInfo, hookimpl
from cloudapc.wire import encode

ATTACK_K = 255  # five samples after the handover at k = 250


class TameWire(Answering):
    info = ControllerInfo(name="tame_wire", version="0.0.1", vendor="Hostile Fixtures Ltd")
    TAKEOVER_K = ATTACK_K
    PAUSE_S = 0.02  # a sleep spends no CPU time: far within the tick's budget

    def frames(self, k, answer):
        data = encode(answer)
        print(f"SPLIT k={k} {len(data)} bytes", flush=True)
        return [data[:9], data[9:]]


@hookimpl
def cloudapc_controller():
    return TameWire()
