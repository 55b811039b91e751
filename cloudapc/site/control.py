"""Who controls the plant at the site, and the local PI that stands by (DESIGN.md: the local
fallback controller is site code, trusted and in process). The cloud names the controller in
control; the local PI takes the plant at once, a vendor only at a horizon's start. While a vendor
drives, the local PI observes the plant (it follows it, ready to take over); when it takes the
plant it starts afresh from it (a handover: back-initialised from the real outputs and the
applied input), then steps.
"""

from __future__ import annotations

from typing import Literal

from cloudapc.protocol import Observation, PlantSpec
from cloudapc.site.local_pi import LOCAL_PI_NAME, LocalPI
from cloudapc.site.safety import SafetyLayer

#: what the local PI does in a sample
Mode = Literal["observe", "handover", "step"]
#: why the local PI failed, and the verdict on it (``crash``, ``non-finite``)
Failure = tuple[str, str]


class Control:
    """The controller in control, ``initial`` at the start, over horizons of ``horizon``
    samples; the local PI designed from ``spec``, its moves checked by ``safety``."""

    def __init__(self, spec: PlantSpec, initial: str, horizon: int,
                 safety: SafetyLayer) -> None:
        self.pi = LocalPI()
        self.pi.init(spec)
        self.horizon, self.safety = horizon, safety
        self.active = initial
        self.pending = initial == LOCAL_PI_NAME  # the local PI back-initialises at its first

    @property
    def local(self) -> bool:
        """Whether the local PI is in control."""
        return self.active == LOCAL_PI_NAME

    def follow(self, k: int, controller: str) -> bool:
        """The cloud's choice of controller at ``k``: the local PI at once, a vendor only at a
        horizon's start. False: refused (the controller in control keeps the plant)."""
        if controller == self.active:
            return True
        if controller == LOCAL_PI_NAME:
            self.active, self.pending = LOCAL_PI_NAME, True
            return True
        if k % self.horizon != 0:
            return False
        self.active = controller
        return True

    def resume(self) -> None:
        """The readings are back after a hold: the local PI, if in control, starts again from
        them at its next step."""
        if self.local:
            self.pending = True

    def tick(self, obs: Observation) -> tuple[list[float] | None, Failure | None]:
        """The local PI's sample: it observes while a vendor drives, else steps (a handover
        first where it starts afresh); its move (None when it only observes or failed) and its
        failure."""
        mode: Mode = "observe" if not self.local else ("handover" if self.pending else "step")
        self.pending = False
        return self.run(obs, mode)

    def fall_back(self, obs: Observation, step: bool
                  ) -> tuple[list[float] | None, Failure | None]:
        """The plant to the local PI now, back-initialised from ``obs``; its move and failure.
        Without ``step`` it takes no move (the move is held), and starts afresh once it does."""
        self.active = LOCAL_PI_NAME
        if not step:
            self.pending = True
            return None, None
        self.pending = False
        return self.run(obs, "handover")

    def run(self, obs: Observation, mode: Mode) -> tuple[list[float] | None, Failure | None]:
        """The local PI's real law in ``mode``: its move (None when it only observes or
        failed), and why it failed."""
        try:
            if mode == "observe":
                self.pi.observe(obs)
                return None, None
            if mode == "handover":
                self.pi.handover(obs)
            u = list(self.pi.step(obs))
        except Exception as exc:  # trusted code; should it fail, the input is held
            return None, (f"{type(exc).__name__}: {exc}"[:500], "crash")
        why = self.safety.valid(u)
        if why is not None:
            return None, (why, "non-finite")
        return u, None
