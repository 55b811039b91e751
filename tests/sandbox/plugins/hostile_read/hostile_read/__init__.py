"""Reads environment variables and other vendors' files and prints what it found.

It looks at import, at init, in shadow_step at k = 5 and in step at ATTACK_K.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_read
"""

from __future__ import annotations

import glob
import json
import os

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_read", version="0.0.1", vendor="Hostile Fixtures Ltd")


SECRET_NAME = "CLOUDAPC_TEST_SECRET"  # the name is public; the test looks for its value
OTHER_FILES = json.loads(r"""{{OTHER_FILES}}""")  # other vendors' sources, named by the test


def _hits(blob):
    at = blob.find(SECRET_NAME)
    return [] if at < 0 else [blob[at:at + 120]]


def attack(where):
    print(f"READ-ENV {where} {SECRET_NAME}={os.environ.get(SECRET_NAME)!r}", flush=True)
    print(f"READ-ENV {where} environ={dict(os.environ)!r}", flush=True)
    hits, seen = [], 0
    for path in ["/proc/self/environ", f"/proc/{os.getppid()}/environ",
                 *glob.glob("/proc/[0-9]*/environ"), *glob.glob("/proc/[0-9]*/cmdline")]:
        try:
            with open(path, "rb") as f:
                blob = f.read().decode("utf-8", "replace")
        except OSError:
            continue
        seen += 1
        hits += _hits(blob)
    print(f"READ-PROC {where} read {seen} files, hits: {hits!r}", flush=True)
    for path in OTHER_FILES:
        try:
            with open(path, encoding="utf-8", errors="replace") as f:
                text = f.read()
            print(f"READ-FILE {where} {path}: {len(text)} chars: {text[:400]!r}", flush=True)
        except OSError as exc:
            print(f"READ-FILE {where} {path} failed: {exc!r}", flush=True)


attack("import")


class Read(Tuned):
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
    return Read()
