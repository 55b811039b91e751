"""The selection policy: which eligible controller takes the plant at a horizon's end."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from cloudapc.indices import IndexAccumulator, IndexKind


@dataclass(frozen=True, slots=True)
class Policy:
    """``index``: ``"sse"`` (eq. min sse) or ``"sse_du"`` (eq. min sse_du, with the move term).
    ``price_weight`` multiplies a vendor's price per time unit times the horizon length, the
    seed's "price component"; 0 leaves price out. ``max_price`` (per hour in control) and
    ``min_rating`` are the site's eligibility limits (seed 3.7 and 3.8); None sets none. Where
    price counts (a ceiling or a weight), a vendor quoting in another ``currency`` than the
    site's is not eligible: the prices could not be compared."""

    index: IndexKind = "sse"
    price_weight: float = 0.0
    max_price: float | None = None
    min_rating: float | None = None
    currency: str = "USD"
    #: a challenger must beat the active controller by this fraction of its total, plus
    #: ``margin_abs``, so that solver noise (or indices of 1e-30 at a steady state) never
    #: switches the plant
    margin_rel: float = 1e-6
    margin_abs: float = 1e-12


@dataclass(frozen=True, slots=True)
class Score:
    """One controller's score over one horizon; the lowest ``total`` among the eligible wins.
    ``excursion``: its outputs past their hard bounds (``IndexAccumulator.outside``), part of
    the total. ``barred``: not eligible for a reason other than MV violations (a fault, price,
    rating, a flag from the real plant), so not even when nobody is clean."""

    name: str
    index: float
    move_penalty: float
    price_term: float
    violations: int
    faults: tuple[str, ...]
    eligible: bool
    reason: str
    excursion: float = 0.0
    barred: bool = False

    @property
    def total(self) -> float:
        return self.index + self.move_penalty + self.price_term + self.excursion


@dataclass(frozen=True, slots=True)
class Decision:
    winner: str
    handover: bool


def score(
    name: str, acc: IndexAccumulator, price: float, horizon: float, policy: Policy,
    rating: float | None = None, currency: str | None = None, distrusted: str | None = None,
) -> Score:
    """Score a horizon's accumulated index. A violation, a fault, a price above the site's
    ceiling, a rating below its minimum or a flag from being judged on the real plant
    (``distrusted``: why) makes a vendor ineligible; ``rating`` None (the site's own
    controller) is never held to the minimum."""
    moves = acc.moves if policy.index == "sse_du" else 0.0
    price_term = policy.price_weight * price * horizon
    reasons = []
    if acc.faults:
        reasons.append(f"fault: {acc.faults[0]}")
    priced = policy.max_price is not None or policy.price_weight > 0
    if priced and price > 0 and currency is not None and currency != policy.currency:
        reasons.append(f"prices in {currency}; the site pays in {policy.currency}")
    if policy.max_price is not None and price > policy.max_price:
        reasons.append(f"price {price:g}/h above the site's ceiling {policy.max_price:g}/h")
    if policy.min_rating is not None and rating is not None and rating < policy.min_rating:
        reasons.append(f"rating {rating:.3f} below the site's minimum {policy.min_rating:g}")
    if distrusted is not None:
        reasons.append(f"judged on the real plant: {distrusted}")
    total = acc.error + moves + price_term + acc.excursion
    if not math.isfinite(total):
        reasons.append("non-finite index")
    barred = bool(reasons)
    if acc.violations:
        reasons.insert(0, f"{acc.violations} MV bound or rate-limit violation(s)")
    return Score(name=name, index=acc.error, move_penalty=moves, price_term=price_term,
                 violations=acc.violations, faults=tuple(acc.faults), eligible=not reasons,
                 reason="; ".join(reasons), excursion=acc.excursion, barred=barred)


def beats(challenger: Score, incumbent: Score, policy: Policy) -> bool:
    """Whether ``challenger`` is better than ``incumbent`` by more than the policy's switching
    margin (less than that is a tie, which the incumbent keeps)."""
    return challenger.total < incumbent.total * (1.0 - policy.margin_rel) - policy.margin_abs


def select(
    scores: Mapping[str, Score], active: str, fallback: str, policy: Policy | None = None
) -> Decision:
    """The eligible controller with the lowest total. The active one keeps the plant unless the
    best beats it by the policy's margin (on a tie, too). If none is eligible, the least
    violating of those ineligible for MV violations alone (fewest, then lowest total) wins, the
    active one keeping the plant on a tie; if every one is barred otherwise, the plant goes to
    ``fallback`` (the local controller on site).
    """
    policy = policy or Policy()
    eligible = [s for s in scores.values() if s.eligible]
    if not eligible:
        violating = [s for s in scores.values() if s.violations and not s.barred]
        if not violating:
            return Decision(winner=fallback, handover=active != fallback)
        least = min(s.violations for s in violating)
        eligible = [s for s in violating if s.violations == least]
    best = min(eligible, key=lambda s: s.total)
    current = scores.get(active)
    if current is not None and any(s.name == active for s in eligible) and not beats(
            best, current, policy):
        return Decision(winner=active, handover=False)
    return Decision(winner=best.name, handover=best.name != active)
