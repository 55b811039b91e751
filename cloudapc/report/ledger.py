"""The ledger for the terminal: ratings, a run's horizons as the seed's Table 3, payments."""

from __future__ import annotations

from typing import Any

from rich.markup import escape
from rich.table import Table


def ratings_table(rows: list[dict[str, Any]], path: str) -> Table:
    t = Table(title=f"vendor ratings from {escape(path)} (new vendors start at 0.500)")
    for col in ("vendor", "rating", "horizons won", "active", "clean", "scored", "violations",
                "faults", "incidents", "paid"):
        t.add_column(col, justify="left" if col == "vendor" else "right")
    for r in rows:
        paid = ", ".join(f"{v:.2f} {c}" for c, v in sorted(r["paid"].items())) or "-"
        t.add_row(escape(r["vendor"]), f"{r['rating']:.3f}", str(r["horizons_won"]),
                  str(r["horizons_active"]), str(r["horizons_clean"]),
                  str(r["horizons_scored"]), str(r["violations"]), str(r["faults"]),
                  str(r["incidents"]), paid)
    return t


def run_table(view: dict[str, Any]) -> Table:
    """Each controller's total index per horizon: the winner green, ineligible marked *."""
    head = view["run"]
    names = [v["name"] for v in view["vendors"] if v["admitted"]]
    t = Table(title=f"run {head['id']}: {escape(head['scenario'])}, started {head['started_at']}"
                    f", {head['status']} (* = not eligible)")
    t.add_column(f"horizon ({head['time_unit']})")
    t.add_column("active")
    for name in names:
        t.add_column(escape(name), justify="right")
    t.add_column("winner")
    t.add_column("paid", justify="right")
    for h in view["horizons"]:
        cells = []
        for name in names:
            s = h["scores"].get(name)
            if s is None:
                cells.append("-")
                continue
            total = "nan" if s["total"] is None else f"{s['total']:.3e}"
            text = total + ("" if s["eligible"] else "*")
            cells.append(f"[bold green]{text}[/]" if name == h["winner"] else text)
        paid = ", ".join(f"{escape(p['vendor'])} {p['amount']:.2f} {p['currency']}"
                         for p in h["payments"]) or "-"
        t.add_row(f"{h['start']:g} - {h['end']:g}", escape(h["active"]), *cells,
                  escape(h["winner"]), paid)
        o = h.get("oracle")
        if o is not None:  # docs/oracle.md
            said = {True: "agrees", False: "differs", None: "?"}[o["agrees"]]
            t.add_row("", "[dim]oracle[/]", *(
                "-" if o["scores"].get(n) is None or o["scores"][n]["total"] is None else
                f"{o['scores'][n]['total']:.3e}" + ("" if o["scores"][n]["eligible"] else "*")
                for n in names), f"{escape(o['winner'])} ({said})",
                "-" if o["regret"] is None else f"regret {o['regret']:.3g}")
    summary = view.get("oracle")
    if summary is not None and summary["agreement"] is not None:
        t.caption = (f"oracle: the shadows' winner agreed on {100 * summary['agreement']:.0f} % "
                     f"of {summary['judged']} horizons; regret {summary['regret']:.4g}")
    return t


def runs_table(rows: list[dict[str, Any]], path: str) -> Table:
    t = Table(title=f"runs in {escape(path)}")
    for col in ("run", "started", "scenario", "horizons", "status", "SSE total", "code"):
        t.add_column(col, justify="right" if col in ("run", "horizons", "SSE total") else "left")
    for r in rows:
        sse = "-" if r["sse_total"] is None else f"{r['sse_total']:.4f}"
        t.add_row(str(r["id"]), r["started_at"], escape(r["scenario"]),
                  f"{r['horizons']}/{r['horizons_planned']}", r["status"] or "incomplete", sse,
                  escape(r["code_version"]))
    return t


def payments_table(view: dict[str, Any], path: str) -> Table:
    scope = f"run {view['run']}" if view["run"] is not None else "all runs"
    t = Table(title=f"payments in {escape(path)} ({scope}): price per hour in control")
    for col in ("vendor", "horizons paid", "hours in control", "amount", "currency"):
        t.add_column(col, justify="left" if col in ("vendor", "currency") else "right")
    for r in view["totals"]:
        t.add_row(escape(r["vendor"]), str(r["horizons"]), f"{r['hours']:.3f}",
                  f"{r['amount']:.2f}", escape(r["currency"]))
    return t
