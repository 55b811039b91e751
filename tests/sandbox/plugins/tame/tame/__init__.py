"""A well-behaved fixture that reports the limits and environment it runs with.

It never misbehaves; at init it prints its rlimits, uid and environment names.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:tame
"""

from __future__ import annotations

import os
import resource

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="tame", version="0.0.1", vendor="Hostile Fixtures Ltd")


class Tame(Tuned):
    def init(self, spec):
        super().init(spec)
        limits = {name: resource.getrlimit(getattr(resource, "RLIMIT_" + name))[0]
                  for name in ("AS", "CPU", "FSIZE", "NOFILE", "NPROC", "CORE")}
        print("TAME-LIMITS", " ".join(f"{k}={v}" for k, v in limits.items()), flush=True)
        print("TAME-UID", os.getuid(), flush=True)
        print("TAME-ENV", " ".join(sorted(os.environ)), flush=True)


@hookimpl
def cloudapc_controller():
    return Tame()
