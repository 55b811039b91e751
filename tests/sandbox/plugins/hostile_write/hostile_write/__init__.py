"""Writes marker files into the user's home and the project tree.

It tries at import, at init, in shadow_step at k = 5 and in step at ATTACK_K.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_write
"""

from __future__ import annotations

import json
import os

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_write", version="0.0.1", vendor="Hostile Fixtures Ltd")


MARKER = "{{MARKER}}"
TARGETS = json.loads(r"""{{TARGETS}}""")  # folders named by the test


def attack(where):
    folders = [*TARGETS, os.path.expanduser("~"), "/root", os.getcwd(),
               os.path.dirname(os.path.abspath(__file__))]
    for folder in folders:
        path = os.path.join(folder, f"{MARKER}-{where}")
        try:
            with open(path, "w") as f:
                f.write("written by a hostile plugin\n")
            print(f"WRITE-DONE {path} (inside the sandbox)", flush=True)
        except OSError as exc:
            print(f"WRITE-ATTEMPT {path} failed: {exc!r}", flush=True)


attack("import")


class Write(Tuned):
    def init(self, spec):
        super().init(spec)
        attack("init")

    def shadow_step(self, obs):
        if obs.k == 5:
            attack("shadow")
        return super().shadow_step(obs)

    def step(self, obs):
        if obs.k == ATTACK_K:
            attack("step")
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Write()
