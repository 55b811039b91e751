"""The controller in control judged on the real plant (docs/selection.md, "Judged on the real
plant"): sample by sample its real index against what its shadow predicted, with the site's
local PI as the yardstick; a vendor far worse than predicted is *flagged*: an incident while in
control, unpaid for that horizon, and never eligible again in the run (*distrusted*).

The :class:`Arbiter` (``arbiter.py``) tells it who drove each sample and asks, at a horizon's
end, for the judgements and who is not to be paid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from cloudapc.model import output_bounds
from cloudapc.runtime.recorder import EventLog
from cloudapc.scenarios import Scenario
from cloudapc.selector import Judgement, RealRecord
from cloudapc.site import LOCAL_PI_NAME


class RealJudge:
    """One run's judging of whoever drives the plant of ``scenario``, flags written to ``log``."""

    def __init__(self, scenario: Scenario, log: EventLog) -> None:
        sel = scenario.selector
        self.log, self.ratio, self.hard = log, sel.real_ratio, sel.real_ratio_hard
        self.real = RealRecord(scenario.W_e, scenario.Psi, output_bounds(scenario.model),
                               trusted=LOCAL_PI_NAME)
        self.distrusted: dict[str, str] = {}  # flagged: why; eligible no more this run
        self.flagged_now: set[str] = set()   # flagged this horizon: not paid for it

    def sample(self, k: int, name: str, r_next: Sequence[float], y_real: Sequence[float],
               y_shadow: Sequence[float], y_local: Sequence[float]) -> None:
        """Sample ``k`` that ``name`` drove (``y_shadow``: its shadow's outputs after it;
        ``y_local``: the local PI's shadow's, the yardstick) added to its real and predicted
        indices (not where the site estimated an output: NaN, no figure of the plant); past
        the hard threshold (``selector.real_ratio_hard``) it is flagged at once."""
        if not all(math.isfinite(v) for v in y_real):  # the site estimated it: not the plant
            return
        self.real.add(name, r_next, y_real, y_shadow, y_local)
        hard = self.hard
        if hard is not None and name not in self.flagged_now and name != LOCAL_PI_NAME:
            j = self.real.judge(name, hard)
            if j.flagged:
                self.flag(k + 1, name, j.text(hard))

    def not_measured(self) -> None:
        """The local PI's loop took the plant over from another's: no measure of the mismatch
        from its samples this horizon."""
        self.real.skip(LOCAL_PI_NAME)

    def flag(self, k: int, name: str, why: str) -> None:
        """``name`` did far worse on the real plant than its shadow said, logged at ``k``."""
        self.log.add(k, "underperformed", name, why, active=True)
        self.flagged_now.add(name)
        self.distrusted.setdefault(name, why)

    def why_distrusted(self, name: str) -> str | None:
        return self.distrusted.get(name)

    def close(self, k: int) -> tuple[Judgement, ...]:
        """The horizon ending with sample ``k``: every vendor that drove it judged, the far
        worse flagged."""
        judged = tuple(self.real.judgements(self.ratio))
        for j in judged:
            if j.flagged and j.controller not in self.flagged_now:
                self.flag(k + 1, j.controller, j.text(self.ratio))
        return judged

    def settle(self) -> None:
        """The horizon's judging over (those flagged in it, ``flagged_now``, are not paid for
        it): the sums cleared for the next."""
        self.flagged_now = set()
        self.real.reset()
        # the site's loop measures the mismatch only where it and its shadow started alike:
        # the first horizon, from the nominal state, before anyone else drove the plant
        self.real.skip(LOCAL_PI_NAME)
