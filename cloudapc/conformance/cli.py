"""``cloudapc-conformance NAME|PATH``: run the conformance kit on one plugin.

Exit status 0 only if every hard check passed (and no expected failure passed); 1 otherwise; 2
for bad use, in one line on stderr. The report always says how many checks ran, passed, failed
and were skipped, and why each was skipped.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from cloudapc.conformance.kit import KitError, Report, Result, parse_expected, resolve, run_kit
from cloudapc.market import SandboxSettings, SessionError, UnknownPlugin
from cloudapc.market.discovery import StoreLocationError
from cloudapc.market.signing import SigningError
from cloudapc.market.trust import Admission, TrustStore
from cloudapc.model import get_plant

COLOUR = {"passed": "green", "failed": "red", "skipped": "yellow", "xfailed": "cyan",
          "xpassed": "red", "error": "magenta"}


def summary(report: Report) -> str:
    c = report.counts
    skipped = [r for r in report.results if r.status == "skipped"]
    why = "".join(f"\n  skipped {r.check}: {r.message}" for r in skipped)
    verdict = "PASSED" if report.ok else "FAILED"
    return (f"{report.target} on {report.plant}: {verdict}: {len(report.results)} checks, "
            f"{c['ran']} ran, {c['passed']} passed, {c['failed']} failed, {c['skipped']} "
            f"skipped, {c['xfailed']} failed as expected, {c['xpassed']} passed unexpectedly, "
            f"{c['error']} errors{why}\n{real_plant(report)}")


def real_plant(report: Report) -> str:
    """The run's real plant, and how to run the same one again."""
    if report.mismatch is None or report.seed is None:
        return "real plant: the nominal model"
    model = get_plant(report.plant)
    return (f"real plant: {report.mismatch.describe(model)} (the same again: --seed "
            f"{report.seed})")


def isolation_warnings(report: Report) -> list[str]:
    """What did not hold around the plugin's sandboxes, one line each."""
    iso = report.isolation or {}
    out = []
    if iso and not iso.get("namespaces"):
        out.append("UNISOLATED (--allow-unisolated, development only): the plugin ran without "
                   "bubblewrap")
    if iso.get("budget") == "wall-clock":
        out.append("NO CGROUP: the latency check timed the wall clock, not the CPU time")
    return out


def table(report: Report) -> Table:
    t = Table(title=f"conformance of {escape(report.target)} on {escape(report.plant)}")
    for col in ("check", "kind", "result", "s", "what it found"):
        t.add_column(col, justify="right" if col == "s" else "left", overflow="fold")
    for r in report.results:
        t.add_row(r.check, r.kind, f"[{COLOUR[r.status]}]{r.status}[/]", f"{r.seconds:.1f}",
                  escape(r.message))
    return t


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="cloudapc-conformance",
        description="Check a controller plugin the way the platform will, through the sandbox "
                    "and wire protocol, before it ships or before a plant admits it.")
    p.add_argument("target", metavar="NAME|PATH",
                   help="an installed plugin's entry-point name, local-pi, or the folder or "
                        "wheel of a plugin distribution")
    p.add_argument("--plant", default="surge-tank", help="the plant model (default surge-tank)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--expected-fail", action="append", default=[], metavar="CHECK=REASON",
                   help="a check known to fail, and why (strict: it fails the run if it passes)")
    p.add_argument("--checks", metavar="A,B", help="run only these checks")
    p.add_argument("--trust-dir", metavar="DIR", help="the trust store the signature check uses")
    p.add_argument("--scaled", action="store_true",
                   help="the plugin sees the spec and every message in scaled units, as on a "
                        "site with scale_for_vendors (docs/scaling.md)")
    p.add_argument("--seed", type=int, metavar="N",
                   help="the seed of the real plant's mismatch (default a fresh one; the report "
                        "says which, so that a failure can be run again)")
    p.add_argument("--allow-unisolated", action="store_true",
                   help="DEVELOPMENT: run the plugin even where bubblewrap cannot isolate it "
                        "(marked in the report)")
    args = p.parse_args(argv)
    err = Console(stderr=True)
    try:
        expected = parse_expected(args.expected_fail)
        names = None
        if args.checks is not None:
            names = [n.strip() for n in args.checks.split(",") if n.strip()]
            if not names:
                raise KitError("--checks names no check; give e.g. --checks bounds,latency")
        target = resolve(args.target)
        store = TrustStore.load(Path(args.trust_dir) if args.trust_dir else None)

        def progress(r: Result) -> None:
            if not args.json:
                err.print(f"  {r.check:<14} [{COLOUR[r.status]}]{r.status}[/] "
                          f"({r.seconds:.1f} s)")

        report = run_kit(target, args.plant, expected, names, admission=Admission(store),
                         progress=progress, scaled=args.scaled,
                         sandbox=SandboxSettings(allow_unisolated=args.allow_unisolated),
                         seed=args.seed)
    except UnknownPlugin as exc:
        print(f"cloudapc-conformance: error: {exc.args[0]}", file=sys.stderr)
        return 2
    except (KitError, SessionError, SigningError, StoreLocationError, OSError) as exc:
        print(f"cloudapc-conformance: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cloudapc-conformance: interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(report.as_json(), indent=2))
    else:
        out = Console() if Console().is_terminal else Console(width=160)
        out.print(table(report))
        for line in isolation_warnings(report):
            out.print(f"[bold yellow]{escape(line)}[/]")
        out.print(escape(summary(report)))
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
