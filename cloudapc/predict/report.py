"""A prediction for the terminal (the ranking, the index per horizon) and as JSON."""

from __future__ import annotations

import math

from rich.markup import escape
from rich.table import Table

from cloudapc.predict.loop import Prediction


def _finite(v: float) -> float | None:
    """JSON has no infinity: a non-finite index is written as null."""
    return v if math.isfinite(v) else None


def ranking_rows(p: Prediction) -> list[dict[str, object]]:
    """The ranking as plain rows (the JSON report's ``ranking``); ``index`` is what is ranked:
    the selector's index over the whole trace with its move and price terms."""
    return [{"rank": e.rank, "controller": e.controller, "index": _finite(e.score.total),
             "error": _finite(e.score.index), "move_penalty": _finite(e.score.move_penalty),
             "price_term": e.score.price_term, "price": e.price, "currency": e.currency,
             "rating": e.rating, "eligible": e.score.eligible, "reason": e.score.reason,
             "horizons_won": e.horizons_won, "hosting": e.hosting} for e in p.ranking]


def report(p: Prediction) -> dict[str, object]:
    """The prediction as JSON-ready data (``compete --predict FILE --json OUT``)."""
    s = p.scenario
    return {
        "trace": p.plan.name, "source": p.plan.source, "scenario": p.plan.base.name,
        "plant": s.plant, "duration_h": s.duration_h, "horizon_h": s.horizon_h,
        "selector_index": s.selector.index, "W_e": list(s.W_e), "W_u": list(s.W_u),
        "policy": {"price_weight": s.selector.price_weight, "max_price": s.selector.max_price,
                   "min_rating": s.selector.min_rating, "currency": s.selector.currency},
        "selected": p.selected,
        "ranking": ranking_rows(p),
        "horizons": [{"index": h.index, "start_h": h.start, "end_h": h.end, "winner": h.winner,
                      "scores": {n: {"index": _finite(sc.total), "eligible": sc.eligible,
                                     "reason": sc.reason} for n, sc in h.scores.items()}}
                     for h in p.horizons],
        "faults": {n: {"t": t, "detail": why} for n, (t, why) in p.faults.items()},
        "refused": dict(p.refused),
        "signatures": {n: v.status for n, v in p.signatures.items()},
        "conformance": dict(p.conformance) if p.conformance else "not checked",
        "wall_s": p.wall_s,
    }


def ranking_table(p: Prediction) -> Table:
    """Rank, controller, whole-trace index, price, eligibility (or why not), horizons won."""
    s = p.scenario
    unit = s.model.time_unit
    t = Table(title=f"predicted ranking on {escape(p.plan.name)}: {s.duration_h:g} {unit}, "
                    f"{len(p.horizons)} horizons of {s.horizon_h:g} {unit}; index "
                    f"{s.selector.index} over the whole trace (lower is better)")
    for col in ("rank", "controller", "index", "price", "eligible", "horizons won"):
        t.add_column(col, justify="left" if col in ("controller", "eligible") else "right")
    for e in p.ranking:
        sc = e.score
        index = f"{sc.total:.4e}" if math.isfinite(sc.total) else "non-finite"
        if e.controller == p.selected:
            index = f"[bold green]{index}[/]"
        price = "site" if e.hosting == "site" else f"{e.price:g} {e.currency}/h"
        eligible = "yes" if sc.eligible else f"[red]no[/]: {escape(sc.reason[:200])}"
        t.add_row(str(e.rank), e.controller, index, price, eligible,
                  f"{e.horizons_won}/{len(p.horizons)}")
    return t


def horizons_table(p: Prediction) -> Table:
    """Each controller's index per horizon of the trace; the best eligible in green."""
    unit = p.scenario.model.time_unit
    names = list(p.y)  # the order they ran in: the local PI first
    t = Table(title="predicted index per evaluation horizon (* = not eligible)")
    t.add_column(f"horizon ({unit})")
    for name in names:
        t.add_column(name, justify="right")
    t.add_column("best")
    for h in p.horizons:
        cells = []
        for name in names:
            sc = h.scores[name]
            text = f"{sc.total:.3e}" + ("" if sc.eligible else "*")
            cells.append(f"[bold green]{text}[/]" if name == h.winner else text)
        t.add_row(f"{h.start:g} - {h.end:g}", *cells, h.winner)
    return t
