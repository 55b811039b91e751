"""``cloudapc-market compete``: run the platform (and each controller alone) on a scenario,
print Tables 2 and 3, record the run in the ledger; with ``--predict``, rank the controllers in
advance instead (``cloudapc.predict.cli``, which shares the admission and hosting helpers here).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)

from cloudapc.cli.common import (
    CliError,
    Subparsers,
    console,
    open_ledger,
    split_names,
    writable_dir,
    writable_file,
)
from cloudapc.cli.hosting import print_admission, print_hosting, print_isolation, sandbox_settings
from cloudapc.ledger import Ledger
from cloudapc.runtime import Competition, Hosting, compete
from cloudapc.scenarios import Scenario, load_scenario
from cloudapc.site import PlantGateway


def _run_with_progress(args: argparse.Namespace, err: Console, scenario: Scenario,
                       ledger: Ledger | None) -> Competition:
    names = split_names(args.controllers)
    n = scenario.n_samples
    with Progress(TextColumn("{task.description:>12}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err, transient=False) as bar:
        tasks: dict[str, TaskID] = {}

        def progress(label: str, k: int) -> None:
            if label not in tasks:
                tasks[label] = bar.add_task(label, total=n)
            if k % 50 == 0 or k == n:
                bar.update(tasks[label], completed=k)

        hosting = Hosting(in_process=args.in_process, sandbox=sandbox_settings(args, scenario))

        def announce(todo: list[str]) -> None:
            err.print(f"admission: running the conformance kit's hard checks on "
                      f"{', '.join(todo)} (versions not yet known to pass; the outcome goes "
                      f"into the ledger)")

        return compete(scenario, names, alone=not args.no_alone, progress=progress,
                       hosting=hosting, ledger=ledger, conformance=not args.skip_conformance,
                       announce=announce, plants=plants_at(args, scenario))


def plants_at(args: argparse.Namespace, scenario: Scenario
              ) -> Callable[[int], PlantGateway] | None:
    """The copies of the plant ``--plant`` names, one a run (None: simulate them here)."""
    if not args.plant:
        return None
    from cloudapc.site.opcua import OpcUaGateway, PlantLinkError

    def plant(i: int) -> PlantGateway:
        try:
            return OpcUaGateway(args.plant, scenario.model, scenario.disturbance_measured, i)
        except PlantLinkError as exc:
            raise CliError(f"--plant {args.plant}: {exc}") from None

    return plant


def cmd_compete(args: argparse.Namespace) -> int:
    if args.predict:  # rank the controllers in advance on a trace: docs/predict.md
        from cloudapc.predict.cli import cmd_predict
        return cmd_predict(args)
    from cloudapc.report import calibration_line, report, table2, table3, write_figures

    json_path = writable_file(Path(args.json), "--json") if args.json else None
    plot_dir = writable_dir(Path(args.plot), "--plot") if args.plot else None
    args.log_dir = writable_dir(Path(args.log_dir), "--log-dir") if args.log_dir else None
    out = console()
    if args.in_process:
        out.print("[bold red]DEBUG: --in-process: vendor plugins run inside the platform's "
                  "process, NOT sandboxed[/]")
    scenario = load_scenario(args.scenario)  # a bad one is reported before the ledger is touched
    if args.no_oracle:
        scenario = scenario.model_copy(
            update={"selector": scenario.selector.model_copy(update={"oracle": False})})
    print_isolation(Console(stderr=True), args, scenario)
    ledger = None if args.no_ledger else open_ledger(args)
    try:
        c = _run_with_progress(args, Console(stderr=True), scenario, ledger)
    finally:
        if ledger is not None:
            ledger.close()
    p = c.platform
    print_admission(out, c.refused, c.signatures, args.skip_conformance)
    st = c.stability  # docs/stability.md; a horizon too short never gets here
    out.print(escape(st.detail) if st.checked else f"[bold yellow]{escape(st.detail)}[/]")
    out.print(f"[bold]{p.scenario.name}[/]: {p.scenario.description}")
    shared = c.vendor_model.line()
    if shared is not None:
        out.print(escape(shared))
    out.print(table2(c))
    out.print(table3(c))
    calibrated = calibration_line(p)
    if calibrated is not None:
        out.print(calibrated)
    out.print(f"violations on the real plant: {p.count('clamp') + p.count('output-bound')} "
              f"({p.count('clamp')} moves clamped, {p.count('output-bound')} samples past an "
              f"output bound), faults: {p.count('fault')}, "
              f"flagged on the real plant: {p.count('underperformed')}, "
              f"handovers: {p.count('handover')}, fallbacks: {p.count('fallback')}, "
              f"restarts: {p.count('restart')}")
    for e in p.events:
        if e.kind in ("fault", "retired", "underperformed"):  # vendor text: never markup
            out.print(f"  {e.kind} of {e.controller} at t = {e.t:.3f}: "
                      f"{e.verdict + ': ' if e.verdict else ''}{escape(e.detail[:300])}")
        elif e.kind in ("site-fault", "fault-cleared", "handover-held"):
            out.print(f"  {e.kind} at t = {e.t:.3f}: {escape(e.detail)}")
    if p.fallback:
        out.print("local PI in control after a fallback: " + ", ".join(
            f"{a:.3f}-{b:.3f} {p.scenario.model.time_unit}" for a, b in p.fallback))
    print_hosting(out, p.hosting)
    if ledger is not None:
        out.print(f"ledger: run {c.run_id} recorded in {escape(str(ledger.path))} "
                  f"({len(p.horizons)} horizons); see `cloudapc-market ledger show --run "
                  f"{c.run_id}` and `cloudapc-market ratings`")
    if json_path is not None:
        json_path.write_text(json.dumps(report(c), indent=2) + "\n", encoding="utf-8")
        out.print(f"report written to {json_path}")
    if plot_dir is not None:
        files = write_figures(c, plot_dir)
        out.print(f"{len(files)} figures written to {plot_dir}")
    return 0


def add_parsers(sub: Subparsers) -> None:
    """``compete``, with ``--predict``."""
    p = sub.add_parser("compete", help="run the platform (and each controller alone)")
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: the seed's case "
                                                      "study)")
    p.add_argument("--json", metavar="FILE", help="write the JSON report here")
    p.add_argument("--predict", metavar="FILE",
                   help="rank the controllers in advance on this reference and disturbance "
                        "trace (TOML, docs/predict.md) on the nominal model; no real plant")
    p.add_argument("--plot", metavar="DIR", help="write the figures (PNG) into this folder")
    p.add_argument("--no-alone", action="store_true",
                   help="skip running each controller alone (the seed's Table 2 rows)")
    p.add_argument("--plant", metavar="URL",
                   help="run on the plant `plant serve --stepped` serves at this OPC UA "
                        "endpoint (opc.tcp://...) instead of simulating it here, a copy for "
                        "the platform and one for each controller alone (--instances; "
                        "docs/deployment.md)")
    p.add_argument("--no-oracle", action="store_true",
                   help="skip replaying each horizon on the true plant (docs/oracle.md): "
                        "faster, without the shadows' agreement and the regret")
    p.add_argument("--controllers", metavar="A,B", help="plugins to run (default: all installed)")
    p.add_argument("--allow-unsigned", action="store_true",
                   help="DEVELOPMENT: also run plugins with no signed manifest (marked unsigned "
                        "everywhere); refused ones never run")
    p.add_argument("--skip-conformance", action="store_true",
                   help="DEVELOPMENT: admit vendors without the conformance kit's hard checks "
                        "(marked in the report)")
    p.add_argument("--allow-unisolated", action="store_true",
                   help="DEVELOPMENT: run vendor plugins even where bubblewrap cannot isolate "
                        "them (marked on the terminal, in the report and the ledger)")
    p.add_argument("--trust-dir", metavar="DIR", help="the trust store (docs/trust.md)")
    p.add_argument("--log-dir", metavar="DIR",
                   help="keep each sandboxed vendor's prints here (truncated), one file each")
    p.add_argument("--in-process", action="store_true",
                   help="DEBUG: run vendor plugins inside the platform's process, unsandboxed "
                        "(marked in every report)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--ledger", metavar="FILE",
                       help="record the run in this ledger (default $CLOUDAPC_LEDGER, else "
                            "~/.local/share/cloudapc/ledger.db)")
    where.add_argument("--no-ledger", action="store_true",
                       help="record nothing (ratings then start neutral)")
    p.set_defaults(func=cmd_compete)
