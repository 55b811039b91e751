"""The controller in control, judged on the real plant (docs/ratings.md, "Judged on the real
plant").

The selector ranks controllers by their shadows on its model; the one it hands the plant to is
then also judged by what it really does. Over the samples a vendor drove the real plant in a
horizon, its **real** index (the site's measurements against the set-point, weighted with
``W_e``, and their excursions past the hard bounds, weighted with ``Psi``, as a shadow is
scored) is set against two figures from the same samples: its **predicted** index (its own
shadow's, which won it the plant) and the **yardstick** (the site's local PI's shadow, an honest
controller's on the same model). A vendor is flagged when its real index is more than
``ratio`` times what its shadow predicted *and* worse than the local PI's shadow: the first
says its shadow did not tell the truth, the second that the truth is worse than what the site's
own controller would have done. Both are held against the real index less a **floor**: what an
error of :data:`AT_SETPOINT` of each output's range would add over the same samples, the
offset the conformance kit calls offset-free. At a steady state every index is tiny and its
ratios mean nothing (1e-14 against 1e-26 is noise); the floor keeps them from counting.
``ratio`` is the site's (``selector.real_ratio``); docs/ratings.md has the honest controllers'
figures on the case study.

The model is not the plant, and an honest loop's real index differs from its shadow's by what
the mismatch does to it. That share is **explained** and taken out before the test: what the
site's own controller showed, the trusted local PI, over the horizons it drove from the same
state as its shadow (the loop says which: the first, from the nominal start, before anyone else
drove the plant), its real index less the floor over its shadow's, the median of those, at
least 1. The real index less the floor is divided by it before it is held against the
prediction and the yardstick. Vendors' records never explain: a second plugin lying by a
little less than the ratio would stretch the allowance of the first.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass

#: an error this share of an output's range counts as being at the set-point (the kit's
#: offset-free tolerance, ``conformance.checks.base.OFFSET_SHARE``)
AT_SETPOINT = 0.002


@dataclass(frozen=True, slots=True)
class Judgement:
    """One vendor's real index over the samples it drove in a horizon, against its shadow's."""

    controller: str
    real: float
    predicted: float
    yardstick: float
    samples: int
    floor: float
    explained: float
    flagged: bool

    def text(self, ratio: float) -> str:
        times = self.real / self.predicted if self.predicted > 0 else float("inf")
        mismatch = (f", {self.explained:.3g} x of it explained by the mismatch as the other "
                    f"loops show" if self.explained > 1 else "")
        return (f"real index {self.real:.4g} over {self.samples} samples in control is "
                f"{times:.3g} x its shadow's {self.predicted:.4g} (allowed {ratio:g} x, above a "
                f"floor of {self.floor:.2g}{mismatch}) and above the local PI's shadow "
                f"{self.yardstick:.4g}")


def flagged(real: float, predicted: float, yardstick: float, ratio: float, floor: float = 0.0,
            explained: float = 1.0) -> bool:
    """The rule: the real index less ``floor``, divided by what the mismatch ``explained``,
    is more than ``ratio`` times the prediction, and worse than the yardstick."""
    excess = (real - floor) / explained
    return excess > ratio * predicted and excess > yardstick


class RealRecord:
    """Running sums, per controller in control this horizon, of its real and predicted indices
    and the yardstick, sample by sample. ``trusted``: the site's own controller, never judged,
    whose loop on the real plant measures what the mismatch does (its ratios)."""

    def __init__(self, W_e: Sequence[float], Psi: Sequence[float],
                 bounds: tuple[Sequence[float], Sequence[float]], trusted: str | None = None
                 ) -> None:
        self.W_e, self.Psi = tuple(W_e), tuple(Psi)
        self.lo, self.hi = (tuple(b) for b in bounds)
        spans = [h - lo for lo, h in zip(self.lo, self.hi, strict=True)]
        #: the floor's share of one sample: an error of AT_SETPOINT of every output's range
        self.floor = sum(w * (AT_SETPOINT * s) ** 2 for w, s in zip(W_e, spans, strict=True))
        self.sums: dict[str, list[float]] = {}  # name: [real, predicted, yardstick, samples]
        self.trusted = trusted
        self.ratios: list[float] = []  # the trusted one's measured horizons: real / predicted
        self.skipped: set[str] = set()  # not summed for the rest of this horizon

    def _e(self, r: Sequence[float], y: Sequence[float]) -> float:
        """One sample's index as the selector scores it: the tracking error and the
        excursion past the hard bounds (docs/selection.md)."""
        e = sum(w * (a - b) ** 2 for w, a, b in zip(self.W_e, r, y, strict=True))
        for p, v, lo, hi in zip(self.Psi, y, self.lo, self.hi, strict=True):
            over = max(0.0, v - hi, lo - v)
            e += p * over * over
        return float(e)

    def add(self, name: str, r: Sequence[float], y_real: Sequence[float],
            y_shadow: Sequence[float], y_yardstick: Sequence[float]) -> list[float]:
        """One sample ``name`` drove: its sums so far (none for a skipped one)."""
        if name in self.skipped:
            return [0.0, 0.0, 0.0, 0]
        s = self.sums.setdefault(name, [0.0, 0.0, 0.0, 0])
        s[0] += self._e(r, y_real)
        s[1] += self._e(r, y_shadow)
        s[2] += self._e(r, y_yardstick)
        s[3] += 1
        return s

    def skip(self, name: str) -> None:
        """``name``'s samples do not count for the rest of the horizon (the site's controller
        where it did not start from its shadow's state: after a fallback or a handover)."""
        self.sums.pop(name, None)
        self.skipped.add(name)

    def explained(self) -> float:
        """How many times its shadow's the mismatch explains of a real index: the median of
        the trusted controller's measured ratios, at least 1 (1 without any)."""
        return max(1.0, statistics.median(self.ratios)) if self.ratios else 1.0

    def judgements(self, ratio: float) -> list[Judgement]:
        """Every vendor that drove the plant this horizon, judged."""
        return [self.judge(name, ratio) for name in self.sums if name != self.trusted]

    def judge(self, name: str, ratio: float) -> Judgement:
        real, pred, yard, n = self.sums[name]
        floor, e = self.floor * n, self.explained()
        return Judgement(name, real, pred, yard, int(n), floor, e,
                         name != self.trusted and flagged(real, pred, yard, ratio, floor, e))

    def reset(self) -> None:
        """The horizon's end: the trusted controller's ratio kept where it drove and neither
        it nor its shadow was at rest (under the floor), the sums cleared."""
        got = self.sums.get(self.trusted) if self.trusted is not None else None
        if got is not None:
            real, pred, _, n = got
            floor = self.floor * n
            if real > floor and pred > floor:
                self.ratios.append((real - floor) / pred)
        self.sums.clear()
        self.skipped.clear()
