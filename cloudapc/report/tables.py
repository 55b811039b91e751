"""The seed's Table 2 (SSE per controller) and Table 3 (index per horizon) for the terminal."""

from __future__ import annotations

from rich.table import Table

from cloudapc.runtime import Competition, RunResult
from cloudapc.selector import Score


def table2(c: Competition) -> Table:
    """SSE of each output and the weighted total: the platform and each controller alone."""
    outputs = [s.name for s in c.platform.scenario.model.outputs]
    t = Table(title="Table 2: whole-run SSE on the real plant (lower is better)")
    t.add_column("controller")
    for name in outputs:
        t.add_column(f"SSE {name}", justify="right")
    t.add_column("SSE total (W_e)", justify="right")
    t.add_column("max move", justify="right")
    rows = [("with platform", c.platform)] + [(f"{n} alone", r) for n, r in c.alone.items()]
    best = min((r.sse_total for _, r in rows[1:]), default=None)
    for label, r in rows:
        total = f"{r.sse_total:.4f}"
        if best is not None and r.sse_total == best:
            total = f"[bold green]{total}[/]"
        t.add_row(label, *(f"{v:.4g}" for v in r.sse), total,
                  " / ".join(f"{m:.1f}" for m in r.max_move))
    return t


def table3(c: Competition) -> Table:
    """Each controller's shadow index per horizon; the winner in green, ineligible marked *,
    a total with an excursion past a hard output bound marked ^ (docs/selection.md). Under
    each horizon, where the oracle ran, its index on the true plant and its winner, and
    whether the shadows' winner agreed (docs/oracle.md)."""
    p = c.platform
    unit = p.scenario.model.time_unit
    t = Table(title="Table 3: shadow index per evaluation horizon (* = not eligible, ^ = with "
                    "an excursion past an output bound)", caption=_oracle_caption(p))
    t.add_column(f"horizon ({unit})")
    t.add_column("active")
    for name in p.controllers:
        t.add_column(name, justify="right")
    t.add_column("winner")
    for h in p.horizons:
        t.add_row(f"{h.start:g} - {h.end:g}", h.active, *_cells(p.controllers, h.scores,
                                                               h.winner), h.winner)
        o = h.oracle
        if o is not None:
            said = {True: "agrees", False: "[bold red]differs[/]", None: "?"}[o.agrees]
            if o.agrees is False and o.miss is not None and o.winner in o.scores:
                best = o.scores[o.winner].total
                said += f", +{100 * o.miss / best:.2g} %" if best > 0 else f", +{o.miss:.2g}"
            cells = _cells(p.controllers, o.scores, o.winner)
            t.add_row("", "[dim]oracle[/]", *(f"[dim]{x}[/]" if x == "-" else x for x in cells),
                      f"{o.winner} ({said})")
    return t


def _cells(names: list[str], scores: dict[str, Score], winner: str) -> list[str]:
    cells = []
    for name in names:
        s = scores.get(name)
        if s is None:
            cells.append("-")
            continue
        text = f"{s.total:.3e}" + ("^" if s.excursion else "") + ("" if s.eligible else "*")
        cells.append(f"[bold green]{text}[/]" if name == winner else text)
    return cells


def _oracle_caption(p: RunResult) -> str | None:
    """The run's agreement and regret, under the table; None without an oracle."""
    if p.agreement is None and p.regret is None:
        return None
    judged = [h.oracle.agrees for h in p.horizons
              if h.oracle is not None and h.oracle.agrees is not None]
    agreement = ("-" if p.agreement is None else
                 f"{sum(judged)} of {len(judged)} horizons ({100 * p.agreement:.0f} %)")
    regret = "-" if p.regret is None else f"{p.regret:.4g}"
    return (f"oracle (each horizon replayed on the true plant, docs/oracle.md): the shadows' "
            f"winner agreed on {agreement}; regret (real index less the oracle's best, "
            f"summed) {regret}")


def calibration_line(p: RunResult) -> str | None:
    """The calibrated gains at the run's end, one line (docs/calibration.md); None if none."""
    if p.gains is None or p.gains_std is None:
        return None
    model, true = p.scenario.model, p.scenario.input_gains()
    parts = [f"{model.inputs[j].name} {p.gains[-1, j]:.4f} +- {p.gains_std[-1, j]:.4f} "
             f"(true {true[j]:g})" for j in model.uncertain_gains]
    return "calibrated gains at the end (docs/calibration.md): " + ", ".join(parts)
