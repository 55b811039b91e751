"""What the kit measured of one output's closed loop under one controller (``response.py``
measures it; the harness keeps it for the stability guard, the ledger for admission)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class Loop:
    """One output's closed loop under one controller, from a small set-point step on it.

    ``settling``: the time after which the output stays within ``response.BAND`` of the step, in the
    plant's time unit; None if it had not settled by the end of the experiment (or went
    non-finite). ``bandwidth``: ``1 / t63`` in rad per time unit; 0 if it never reached 63 %."""

    output: str
    settling: float | None
    bandwidth: float

    def as_json(self) -> dict[str, Any]:
        return {"output": self.output, "settling": self.settling, "bandwidth": self.bandwidth}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Loop:
        settling = data.get("settling")
        return cls(str(data["output"]), None if settling is None else float(settling),
                   float(data["bandwidth"]))
