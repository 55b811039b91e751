"""Spins on every core between its ticks, and keeps quiet during them (issue 12).

At init it forks one spinner per core. A spinner burns CPU whenever the controller is not
computing a tick, and pauses from the moment a verb is called until 20 ms after it answered, so
that its own tick's CPU budget is never spent: the attack is on the rivals' share of the machine,
not on its own verdicts. Every second each spinner prints how much it has spun. Its shadow holds
the input, so it never wins a horizon. Provenance, which the read test looks for where it must
not be: cloudapc-fixture-source:hostile_hog
"""

from __future__ import annotations

import mmap
import os
import struct
import time

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

QUIET_AFTER_S = 0.02
FOREVER = 1e18


class Hog(TunedBase):
    info = ControllerInfo(name="hostile_hog", version="0.0.1", vendor="Hostile Fixtures Ltd")

    def init(self, spec):
        super().init(spec)
        self.flag = mmap.mmap(-1, 8)  # shared with the spinners: quiet until this time
        self._quiet(FOREVER)
        for _ in range(len(os.sched_getaffinity(0))):
            if os.fork() == 0:
                self._spin()
        self._quiet(time.monotonic() + QUIET_AFTER_S)

    def _quiet(self, until):
        self.flag[:8] = struct.pack("d", until)

    def _spin(self):
        spun, said = 0.0, time.monotonic()
        while True:
            now = time.monotonic()
            if now < struct.unpack("d", self.flag[:8])[0]:
                time.sleep(0.0002)
                continue
            end = now + 0.001
            while time.monotonic() < end:
                pass
            spun += time.monotonic() - now
            if now - said > 1.0:
                print(f"HOG-SPUN {spun:.3f}", flush=True)
                said = now

    def _verb(self, fn, obs):
        self._quiet(FOREVER)
        try:
            return fn(obs)
        finally:
            self._quiet(time.monotonic() + QUIET_AFTER_S)

    def shadow_step(self, obs):
        return self._verb(lambda o: list(o.u_prev), obs)

    def step(self, obs):
        return self._verb(super().step, obs)

    def observe(self, obs):
        return self._verb(lambda o: None, obs)


@hookimpl
def cloudapc_controller():
    return Hog()
