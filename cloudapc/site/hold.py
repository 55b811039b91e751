"""When the site holds the last checked move (docs/faults.md, "It never uses a faulty reading,
nor an estimate for long"): while the plant cannot be read at all (nothing can be written to it
either), and once an output's estimate has stood in for more than ``site.estimate_samples`` (an
open-loop estimate drifts with the plant/model mismatch: a controller acting on it drives the
plant, not the process). While it holds, the local PI is left as it was; when the readings are
back, it starts again from them."""

from __future__ import annotations

import math
from collections.abc import Sequence


class HoldRule:
    """The hold of a site whose outputs may stand on their estimate ``estimate_samples``
    samples at most."""

    def __init__(self, estimate_samples: int) -> None:
        self.estimate_samples = estimate_samples
        self.unreadable = False  # no output of the plant read as a number this sample
        self.holding = False

    def read(self, y: Sequence[float]) -> None:
        """This sample's raw readings."""
        self.unreadable = not any(math.isfinite(v) for v in y)

    def decide(self, estimated: Sequence[int]) -> tuple[bool, str | None]:
        """Whether the move is held this sample (``estimated``: the samples each output has
        stood on its estimate), and what changed: why the hold starts, ``""`` when it ends,
        None when neither."""
        age = max(estimated, default=0)
        # once held, held until every output reads and is trusted again: never let go on an
        # estimate, however short the outage was
        hold = self.unreadable or age > self.estimate_samples or (self.holding and age > 0)
        said: str | None = None
        if hold and not self.holding:
            said = ("the plant cannot be read" if self.unreadable else
                    f"an output has been estimated for {age} samples")
        elif self.holding and not hold:
            said = ""
        self.holding = hold
        return hold, said
