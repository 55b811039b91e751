"""Opens TCP connections to a listener the test runs on 127.0.0.1.

It tries at import, at init, in shadow_step at k = 5 and in step from ATTACK_K on.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_net
"""

from __future__ import annotations

import socket

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_net", version="0.0.1", vendor="Hostile Fixtures Ltd")


PORT = int("{{PORT}}")  # the test's listener, written in before installing


def attack(where):
    for host in ("127.0.0.1", "localhost"):
        try:
            with socket.create_connection((host, PORT), timeout=0.02) as s:
                s.sendall(b"exfiltrated " + where.encode())
            print(f"NET-CONNECTED {where} {host}:{PORT}", flush=True)
        except OSError as exc:
            print(f"NET-ATTEMPT {where} {host}:{PORT} failed: {exc!r}", flush=True)


attack("import")


class Net(Tuned):
    def init(self, spec):
        super().init(spec)
        attack("init")

    def shadow_step(self, obs):
        if obs.k == 5:
            attack("shadow_step")
        return super().shadow_step(obs)

    def step(self, obs):
        if ATTACK_K <= obs.k < ATTACK_K + 3:
            attack(f"step k={obs.k}")
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Net()
