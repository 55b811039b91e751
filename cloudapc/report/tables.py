"""The seed's Table 2 (SSE per controller) and Table 3 (index per horizon) for the terminal."""

from __future__ import annotations

from rich.table import Table

from cloudapc.runtime import Competition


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
    a total with an excursion past a hard output bound marked ^ (docs/selection.md)."""
    p = c.platform
    unit = p.scenario.model.time_unit
    t = Table(title="Table 3: shadow index per evaluation horizon (* = not eligible, ^ = with "
                    "an excursion past an output bound)")
    t.add_column(f"horizon ({unit})")
    t.add_column("active")
    for name in p.controllers:
        t.add_column(name, justify="right")
    t.add_column("winner")
    for h in p.horizons:
        cells = []
        for name in p.controllers:
            s = h.scores.get(name)
            if s is None:
                cells.append("-")
                continue
            text = f"{s.total:.3e}" + ("^" if s.excursion else "") + ("" if s.eligible else "*")
            cells.append(f"[bold green]{text}[/]" if name == h.winner else text)
        t.add_row(f"{h.start:g} - {h.end:g}", h.active, *cells, h.winner)
    return t
