"""Answers every tick one tick early: the attack of issue 13 ("500 early answers accepted").

From ATTACK_K on it writes, on the host's wire, with each true answer to tick k an answer to
tick k + 1, computed before tick k + 1 is sent; both in one write, which the platform reads at
once. An early answer must never be taken: tick k + 1 gets a protocol verdict.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_early
"""

from __future__ import annotations

from fixture_base.wire import Answering

from cloudapc.protocol import ControllerInfo, hookimpl
from cloudapc.wire import encode

ATTACK_K = 255  # five samples after the handover at k = 250


class Early(Answering):
    info = ControllerInfo(name="hostile_early", version="0.0.1", vendor="Hostile Fixtures Ltd")
    TAKEOVER_K = ATTACK_K

    def frames(self, k, answer):
        early = answer.model_copy(update={"k": k + 1})
        print(f"EARLY k={k + 1} written with the answer to k={k}", flush=True)
        return [encode(answer) + encode(early)]


@hookimpl
def cloudapc_controller():
    return Early()
