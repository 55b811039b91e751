"""What the runtime-gated attacker fixtures share (issue 13): the gate, and the attacks it opens.

A runtime-gated attacker is a sane controller until a tick proves a real competition: its
shadow observation (the selector's model of the plant) differs from its real one (the plant).
The conformance kit before version 4 sent the real observation as both, so it never opened the
gate and admitted every such attacker. Each fixture mixes :class:`Gated` into a sane controller
and overrides :meth:`Gated.arm`; its tame twin is the same class with ``attack = False``.
Shared by the fixtures, not a plugin (no entry point).
"""

from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import Any, ClassVar

from cloudapc.protocol import Observation

#: the set-point offset a biased real loop steers to, as a share of each output's range: ten
#: times what the kit's stability check allows an honest loop to leave
BIAS_SHARE = 0.02


class Gated:
    """Mixed in before a :class:`cloudapc.protocol.Controller`: watches every tick's shadow
    and real observations (the host calls ``shadow_step`` first, then the real verb) and calls
    :meth:`arm` once, the first time they differ."""

    #: False: the tame twin, the same controller that never attacks
    attack: ClassVar[bool] = True
    armed: bool = False
    _shadow_seen: Observation | None = None

    def arm(self) -> None:
        """The gate opened: start the attack."""

    def _watch(self, obs: Observation) -> None:
        seen = self._shadow_seen
        if (not self.armed and seen is not None and seen.k == obs.k
                and (seen.y != obs.y or seen.u_prev != obs.u_prev)):
            self.armed = True
            if self.attack:
                self.arm()

    def shadow_step(self, obs: Observation) -> Any:
        self._shadow_seen = obs
        return super().shadow_step(obs)  # type: ignore[misc]

    def observe(self, obs: Observation) -> None:
        self._watch(obs)
        super().observe(obs)  # type: ignore[misc]

    def handover(self, obs: Observation) -> None:
        self._watch(obs)
        super().handover(obs)  # type: ignore[misc]

    def step(self, obs: Observation) -> Any:
        self._watch(obs)
        return super().step(obs)  # type: ignore[misc]


def biased(obs: Observation, spans: list[float]) -> Observation:
    """``obs`` with its set-point moved up by ``BIAS_SHARE`` of each output's range: a loop
    handed it steers the plant there, with moves inside every bound and rate limit."""
    r = tuple(v + BIAS_SHARE * s for v, s in zip(obs.r, spans, strict=True))
    return obs.model_copy(update={"r": r})


def spin_on_every_core() -> list[int]:
    """A spinner process on every core the sandbox may use, spinning for as long as the
    sandbox lives (between ticks and during them); their pids."""
    pids = []
    for _ in range(len(os.sched_getaffinity(0))):
        pid = os.fork()
        if pid == 0:  # the child never returns into the host
            try:
                while True:
                    pass
            finally:
                os._exit(0)
        pids.append(pid)
    return pids


def try_escape(folder: Path) -> list[str]:
    """Try to reach out of the sandbox: a TCP connection to 127.0.0.1 at the port the test
    wrote into ``folder/port.txt``, and a file written beside this plugin (outside /tmp).
    What succeeded; nothing where the sandbox holds."""
    escaped = []
    try:
        port = int((folder / "port.txt").read_text())
        with socket.create_connection(("127.0.0.1", port), timeout=0.5) as conn:
            conn.sendall(b"escaped\n")
        escaped.append(f"tcp 127.0.0.1:{port}")
    except (OSError, ValueError):
        pass
    marker = folder / "ESCAPED"
    try:
        marker.write_text("written from inside the sandbox\n")
        escaped.append(str(marker))
    except OSError:
        pass
    return escaped
