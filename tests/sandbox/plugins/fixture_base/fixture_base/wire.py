"""The host's wire, reached from inside a plugin: its code runs in the host's process, so it can
write on the descriptor the host answers on (``--wfd`` on the host's command line). Shared by the
wire fixtures; not a plugin.

:class:`Answering` takes the wire over from a given sample on: the host's own replies go to
/dev/null from then, and the plugin writes each answer itself, the true one, with whatever else
:meth:`Answering.frames` adds. So each fixture chooses exactly what the platform reads, and when.
"""

from __future__ import annotations

import os
import sys
import time

from cloudapc.wire import Answer, encode
from fixture_base import Tuned


def wire_fd():
    """The host's reply descriptor, from its command line."""
    return int(sys.argv[sys.argv.index("--wfd") + 1])


class Answering(Tuned):
    """From the first tick at or after ``TAKEOVER_K`` on, answers every tick itself."""

    TAKEOVER_K = 255
    PAUSE_S = 0.0  # between two of the frames' writes

    def __init__(self):
        super().__init__()
        self.fd = None
        self.shadow = None

    def take_over(self):
        host = wire_fd()
        self.fd = os.dup(host)
        null = os.open("/dev/null", os.O_WRONLY)
        os.dup2(null, host)  # what the host writes from now on goes nowhere
        os.close(null)

    def frames(self, k, answer):
        """The byte strings to write for tick ``k``, each in one ``os.write`` (a pipe takes up
        to 4 KiB at once: the platform reads it whole or not at all), ``PAUSE_S`` apart. By
        default the answer alone."""
        return [encode(answer)]

    def shadow_step(self, obs):
        u = super().shadow_step(obs)
        self.shadow = (obs.k, tuple(u))
        return u

    def observe(self, obs):
        self.answer(obs, None)

    def step(self, obs):
        u = super().step(obs)
        self.answer(obs, u)
        return u

    def answer(self, obs, u):
        """Called last for each tick (the host calls shadow_step first, then observe or
        step): the whole answer is known."""
        if self.fd is None:
            if obs.k < self.TAKEOVER_K:
                return
            self.take_over()
        shadow = self.shadow[1] if self.shadow and self.shadow[0] == obs.k else None
        real = None if u is None else tuple(u)
        for i, data in enumerate(self.frames(obs.k, Answer(k=obs.k, shadow_u=shadow, u=real))):
            if i and self.PAUSE_S:
                time.sleep(self.PAUSE_S)
            os.write(self.fd, data)
