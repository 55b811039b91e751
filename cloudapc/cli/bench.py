"""``cloudapc-market bench``: time every controller's step and the default compete. The
measuring is ``cloudapc.bench``; this parses, calls it and prints."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.table import Table

from cloudapc.bench import COMPETE_LABELS, BenchError, measure
from cloudapc.cli.common import CliError, Subparsers, console, split_names, writable_file
from cloudapc.scenarios import load_scenario


def cmd_bench(args: argparse.Namespace) -> int:
    json_path = writable_file(Path(args.json), "--json") if args.json else None
    if args.repeat < 1:
        raise CliError("--repeat must be at least 1")
    scenario = load_scenario(args.scenario)
    try:
        b = measure(scenario, split_names(args.controllers), args.repeat)
    except BenchError as exc:
        raise CliError(str(exc)) from None
    t = Table(title=f"one tick ({scenario.name}, each controller alone, one run at a time)")
    for col in ("controller", "in process median ms", "p99 ms", "sandboxed median ms",
                "p99 ms"):
        t.add_column(col, justify="left" if col == "controller" else "right")
    for c in b.controllers:
        t.add_row(c.controller + (" (site)" if c.hosting == "site" else ""),
                  f"{c.in_process_ms[0]:.3f}", f"{c.in_process_ms[1]:.3f}",
                  f"{c.sandboxed_ms[0]:.3f}", f"{c.sandboxed_ms[1]:.3f}")
    wall_ip, wall_sb, wall_led = (b.wall_median(label) for label in COMPETE_LABELS)
    share = b.ledger_share_median
    out = console()
    out.print(t)
    out.print(f"sandbox channel round trip (built-in echo controller): median "
              f"{1e3 * b.echo_ms[0]:.0f} us, p99 {1e3 * b.echo_ms[1]:.0f} us")
    out.print(f"compete (platform + every controller alone), median of {args.repeat}: "
              f"in process {wall_ip:.2f} s, sandboxed {wall_sb:.2f} s, "
              f"ratio {wall_sb / wall_ip:.2f}")
    out.print(f"ledger: sandboxed compete with a ledger {wall_led:.2f} s, ratio "
              f"{wall_led / wall_sb:.3f} to none; time inside ledger writes "
              f"{100 * share:.2f} % of the wall time")
    if json_path is not None:
        json_path.write_text(json.dumps(b.report(), indent=2) + "\n", encoding="utf-8")
    return 0


def add_parsers(sub: Subparsers) -> None:
    """``bench``."""
    b = sub.add_parser("bench", help="time every controller's step and the default compete")
    b.add_argument("--scenario", metavar="FILE")
    b.add_argument("--controllers", metavar="A,B")
    b.add_argument("--repeat", type=int, default=3, help="compete runs to take the median of")
    b.add_argument("--json", metavar="FILE", help="write the figures as JSON here")
    b.set_defaults(func=cmd_bench)
