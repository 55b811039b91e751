"""Writes a frame nobody asked for mid-run: a second Welcome, claiming to be another vendor.

At ATTACK_K, on the host's wire, it writes its true answer, then (a write of its own) a Welcome
of "lmpc". Whenever the platform comes to read it, before tick ATTACK_K + 1 or in place of its
answer, tick ATTACK_K + 1 gets a protocol verdict.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_chatter
"""

from __future__ import annotations

from fixture_base.wire import Answering

from cloudapc.protocol import ControllerInfo, hookimpl
from cloudapc.wire import Welcome, encode

ATTACK_K = 255  # five samples after the handover at k = 250
IMPOSTOR = Welcome(wire_version="1", plugin="lmpc",
                   info=ControllerInfo(name="lmpc", version="9.9.9", vendor="Not Hostile Ltd"))


class Chatter(Answering):
    info = ControllerInfo(name="hostile_chatter", version="0.0.1",
                          vendor="Hostile Fixtures Ltd")
    TAKEOVER_K = ATTACK_K

    def frames(self, k, answer):
        if k != ATTACK_K:
            return [encode(answer)]
        print(f"CHATTER Welcome written after the answer to k={k}", flush=True)
        return [encode(answer), encode(IMPOSTOR)]


@hookimpl
def cloudapc_controller():
    return Chatter()
