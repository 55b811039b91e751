"""``cloudapc-market compete --predict FILE``: the prediction from the command line.

Reached through ``compete``'s own options (scenario, controllers, admission, hosting, ledger),
so that a prediction admits and hosts the vendors exactly as the competition it foretells.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cloudapc.cli.common import (
    CliError,
    console,
    open_ledger,
    split_names,
    writable_dir,
    writable_file,
)
from cloudapc.cli.hosting import print_admission, print_isolation, sandbox_settings
from cloudapc.ledger import Ledger, default_path
from cloudapc.predict.loop import Prediction, predict
from cloudapc.predict.report import horizons_table, ranking_table, report
from cloudapc.predict.trace import PredictionPlan, load_trace
from cloudapc.runtime.sessions import Hosting
from cloudapc.scenarios import load_scenario


def _ledger(args: argparse.Namespace, out: Console) -> Ledger | None:
    """The ratings' ledger: none with ``--no-ledger``; read-only unless the conformance kit
    runs, whose admission outcomes are recorded as ``compete`` records them."""
    if args.no_ledger:
        return None
    path = Path(args.ledger) if args.ledger else default_path()
    if args.skip_conformance:
        if not path.is_file():
            out.print(f"ledger: none at {escape(str(path))} yet: every vendor rated neutral")
            return None
        return Ledger(path, readonly=True)
    return open_ledger(args)


def _run(args: argparse.Namespace, plan: PredictionPlan, ledger: Ledger | None) -> Prediction:
    scenario = plan.scenario
    hosting = Hosting(in_process=args.in_process, sandbox=sandbox_settings(args, scenario))
    n = plan.scenario.n_samples
    err = Console(stderr=True)  # progress and admission notes, as compete prints them
    with Progress(TextColumn("{task.description:>12}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err, transient=False) as bar:
        task = bar.add_task("prediction", total=n)

        def progress(k: int) -> None:
            if k % 50 == 0 or k == n:
                bar.update(task, completed=k)

        def announce(todo: list[str]) -> None:
            err.print(f"admission: running the conformance kit's hard checks on "
                      f"{', '.join(todo)} (versions not yet known to pass; the outcome goes "
                      f"into the ledger)")

        return predict(plan, split_names(args.controllers), hosting=hosting, ledger=ledger,
                       conformance=not args.skip_conformance, progress=progress,
                       announce=announce)


def cmd_predict(args: argparse.Namespace) -> int:
    """Rank the controllers on the trace in ``args.predict`` and say which would be selected."""
    if args.plot:
        raise CliError("--predict draws no figures; drop --plot")
    json_path = writable_file(Path(args.json), "--json") if args.json else None
    args.log_dir = writable_dir(Path(args.log_dir), "--log-dir") if args.log_dir else None
    out = console()
    if args.in_process:
        out.print("[bold red]DEBUG: --in-process: vendor plugins run inside the platform's "
                  "process, NOT sandboxed[/]")
    plan = load_trace(args.predict, load_scenario(args.scenario))  # before the ledger is touched
    print_isolation(Console(stderr=True), args, plan.scenario)
    ledger = _ledger(args, out)
    try:
        p = _run(args, plan, ledger)
    finally:
        if ledger is not None:
            ledger.close()
    print_admission(out, p.refused, p.signatures, args.skip_conformance)
    s = p.plan.base
    out.print(f"[bold]prediction[/] on {escape(p.plan.source)} ({escape(p.plan.name)}) for "
              f"scenario {escape(s.name)}: every controller on the nominal model of "
              f"{escape(s.plant)}, no real plant")
    out.print(ranking_table(p))
    out.print(horizons_table(p))
    for name, (t, why) in p.faults.items():  # vendor text: never read as markup
        out.print(f"  fault of {name} at t = {t:.3f}: {escape(why[:300])}")
    none = "" if p.ranking[0].score.eligible else " (no controller is eligible: the fallback)"
    out.print(f"would select: [bold]{p.selected}[/]{none}")
    out.print("the prediction is not a run: nothing of it is recorded in the ledger")
    if json_path is not None:
        json_path.write_text(json.dumps(report(p), indent=2) + "\n", encoding="utf-8")
        out.print(f"prediction written to {json_path}")
    return 0
