"""``cloudapc-market ratings`` and ``cloudapc-market ledger``: read and audit the ledger
(docs/ledger.md, docs/ratings.md)."""

from __future__ import annotations

import argparse
from typing import Any

from rich.markup import escape

from cloudapc.cli.common import Subparsers, console, open_ledger, print_json
from cloudapc.ledger import views as ledger_views


def cmd_ratings(args: argparse.Namespace) -> int:
    with open_ledger(args, readonly=True) as led:
        rows = ledger_views.ratings(led)
        if args.json:
            print_json(rows)
        elif not rows:
            print(f"ledger {led.path} has no scored horizons yet")
        else:
            from cloudapc.report.ledger import ratings_table
            console().print(ratings_table(rows, str(led.path)))
    return 0


def cmd_ledger(args: argparse.Namespace) -> int:
    from cloudapc.report.ledger import payments_table, run_table, runs_table

    views = ledger_views
    out = console()
    with open_ledger(args, readonly=True) as led:
        if args.action == "verify":
            v = views.verify(led)
            if args.json:
                print_json(v)
            elif v["ok"]:  # plain: the head hash is for copying, never wrapped
                print(f"ledger {v['ledger']}: intact: {v['rows']} rows verified, chain head "
                      f"{v['head']}")
            else:
                if v["problem"]:
                    out.print(f"ledger {escape(v['ledger'])}: [bold red]TAMPERED[/]: first row "
                              f"that does not match: {escape(v['problem'])} ({v['rows']} rows "
                              f"before it verified)")
                if v["missing_triggers"]:
                    out.print(f"ledger {escape(v['ledger'])}: [bold red]append-only guard "
                              f"removed[/]: triggers missing or altered: "
                              f"{', '.join(v['missing_triggers'])}")
            return 0 if v["ok"] else 1
        if args.action == "runs":
            rows = led.runs()
            if args.json:
                print_json(rows)
            else:
                out.print(runs_table(rows, str(led.path)))
        elif args.action == "show":
            view = views.run(led, args.run)
            if args.json:
                print_json(view)
                return 0
            out.print(run_table(view))
            out.print(escape(model_line(view)))
            for h in view["horizons"]:
                for e in h["events"]:
                    if e["kind"] in ("fault", "retired", "fallback", "clamp", "output-bound",
                                     "underperformed"):
                        out.print(f"  {e['kind']} of {escape(e['controller'])} at t = "
                                  f"{e['t']:.3f}: {escape(e['detail'][:300])}")
            refused = [v for v in view["vendors"] if not v["admitted"]]
            for v in refused:
                out.print(f"  not run: {escape(v['name'])}: {escape(v['refused_reason'] or '')}")
        else:
            view = views.payments(led, args.run)
            if args.json:
                print_json(view)
            else:
                out.print(payments_table(view, str(led.path)))
    return 0


def model_line(view: dict[str, Any]) -> str:
    """The model the run's vendors were given and, where the selector calibrated, its gains at
    the last horizon (docs/calibration.md)."""
    vm = view["vendor_model"]
    given = ("the nominal model" if vm["given"] == "nominal" else
             "the calibrated model (" + ", ".join(f"{n} {g:.4f}" for n, g in vm["gains"].items())
             + f", from run {vm['from_run']})")
    line = f"vendors were given {given}"
    last = next((h["calibration"] for h in reversed(view["horizons"]) if h["calibration"]), None)
    if last is not None:
        line += "; calibrated at the last horizon: " + ", ".join(
            f"{n} {c['gain']:.4f} +- {c['std']:.4f}" for n, c in last.items())
    return line


def add_parsers(sub: Subparsers) -> None:
    """``ratings`` and ``ledger``."""
    ra = sub.add_parser("ratings", help="vendor ratings from the ledger's whole history")
    ra.add_argument("--ledger", metavar="FILE")
    ra.add_argument("--json", action="store_true")
    ra.set_defaults(func=cmd_ratings)

    lg = sub.add_parser("ledger", help="read and audit the ledger")
    lg.add_argument("action", choices=("show", "runs", "payments", "verify"),
                    help="show: a run's horizons (Table 3); runs: every run; payments: what is "
                         "owed; verify: walk the hash chain")
    lg.add_argument("--run", type=int, metavar="ID", help="one run (show: default the latest)")
    lg.add_argument("--ledger", metavar="FILE")
    lg.add_argument("--json", action="store_true")
    lg.set_defaults(func=cmd_ledger)
