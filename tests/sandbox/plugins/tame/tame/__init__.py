"""A well-behaved fixture that reports the limits and environment it runs with.

It never misbehaves; at init it prints its rlimits, uid and environment names, every mount point
it can see (``/proc/self/mountinfo``) and every distribution Python finds: what a plugin can learn
of who else competes.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:tame
"""

from __future__ import annotations

import importlib.metadata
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
        with open("/proc/self/mountinfo") as f:
            mounts = [line.split()[4] for line in f if len(line.split()) > 4]
        print("TAME-MOUNTS", " ".join(mounts), flush=True)
        names = sorted({d.metadata["Name"] or "?" for d in importlib.metadata.distributions()})
        print("TAME-DISTS", " ".join(names), flush=True)


@hookimpl
def cloudapc_controller():
    return Tame()
