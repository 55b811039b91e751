"""``cloudapc-market``: run competitions and benchmarks from the command line.

Every expected failure (a bad scenario, an unknown controller, an unwritable path) ends in one
line on stderr and exit status 2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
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
from rich.table import Table

from cloudapc.bench import COMPETE_LABELS, BenchError, measure
from cloudapc.conformance.kit import KitError
from cloudapc.ledger import Ledger, LedgerError, default_path
from cloudapc.ledger import views as ledger_views
from cloudapc.market import (
    SandboxSettings,
    SessionError,
    UnknownPlugin,
)
from cloudapc.market.sandboxed import isolation
from cloudapc.market.signing import (
    SigningError,
    Verdict,
    key_id,
    load_private,
    new_key,
    sign_tree,
    sign_wheel,
)
from cloudapc.market.trust import Admission, TrustStore, check_installed
from cloudapc.runtime import (
    Competition,
    Hosting,
    compete,
)
from cloudapc.scenarios import Scenario, ScenarioError, load_scenario


def console() -> Console:
    """Standard output; at least 120 columns when it is not a terminal, so tables stay whole."""
    term = Console()
    return term if term.is_terminal else Console(width=max(term.width, 120))


class CliError(Exception):
    """An expected failure: printed as one line, exit status 2."""


def writable_file(path: Path, what: str) -> Path:
    """Check before a long run that ``path`` can be written, by opening it for appending."""
    if path.is_dir():
        raise CliError(f"{what} {path} is a directory; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise CliError(f"{what} {path}: the folder {parent} does not exist")
    existed = path.exists()
    try:
        with path.open("a", encoding="utf-8"):
            pass
    except OSError as exc:
        raise CliError(f"{what} {path} is not writable: {exc.strerror or exc}") from None
    if not existed:
        path.unlink()
    return path


def writable_dir(path: Path, what: str) -> Path:
    """Make the folder ``path`` (and its parents) if need be, and check it can be written."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"{what} {path} cannot be created: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK):
        raise CliError(f"{what} {path} is not writable")
    return path


def split_names(arg: str | None) -> list[str] | None:
    """``A,B`` as a list of names; ``None`` (no flag given) stays ``None``: all installed."""
    return None if arg is None else [n.strip() for n in arg.split(",") if n.strip()]


def open_ledger(args: argparse.Namespace, readonly: bool = False) -> Ledger:
    """``--ledger FILE``, else the per-user default (whose folder is made when writing)."""
    path = Path(args.ledger) if args.ledger else default_path()
    if not args.ledger and not readonly:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CliError(f"the default ledger's folder {path.parent} cannot be made "
                           f"({exc.strerror or exc}); give --ledger FILE") from None
    return Ledger(path, readonly=readonly)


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
                       announce=announce)


def sandbox_settings(args: argparse.Namespace, scenario: Scenario) -> SandboxSettings:
    """The sandboxes of ``compete`` and ``compete --predict``, from their common flags."""
    return SandboxSettings(
        require_isolation=scenario.site.require_isolation,
        allow_unisolated=args.allow_unisolated, log_dir=args.log_dir,
        admission=Admission(trust_store(args), allow_unsigned=args.allow_unsigned))


def print_isolation(err: Console, args: argparse.Namespace, scenario: Scenario) -> None:
    """Refuse in one line where vendors cannot be isolated (fail closed), or say at the start
    what does not hold around their sandboxes (docs/sandbox.md)."""
    if args.in_process:
        return
    for line in isolation(sandbox_settings(args, scenario)).warnings():
        err.print(f"[bold yellow]{escape(line)}[/]")


def print_admission(out: Console, refused: dict[str, str], signatures: dict[str, Verdict],
                    skipped_conformance: bool) -> None:
    """Who was not run and why, who ran unsigned, and whether the kit was skipped."""
    for name, why in refused.items():
        out.print(f"[bold red]not run[/]: {name}: {escape(why)}")
    for name, v in signatures.items():
        if v.status == "unsigned" and name not in refused:
            out.print(f"[bold yellow]UNSIGNED[/] (--allow-unsigned): {name}")
    if skipped_conformance:
        out.print("[bold yellow]NOT CHECKED[/] (--skip-conformance): vendors admitted without "
                  "the conformance kit")


def cmd_compete(args: argparse.Namespace) -> int:
    if args.predict:  # rank the controllers in advance on a trace: docs/predict.md
        from cloudapc.predict.cli import cmd_predict
        return cmd_predict(args)
    from cloudapc.report import report, table2, table3, write_figures

    json_path = writable_file(Path(args.json), "--json") if args.json else None
    plot_dir = writable_dir(Path(args.plot), "--plot") if args.plot else None
    args.log_dir = writable_dir(Path(args.log_dir), "--log-dir") if args.log_dir else None
    out = console()
    if args.in_process:
        out.print("[bold red]DEBUG: --in-process: vendor plugins run inside the platform's "
                  "process, NOT sandboxed[/]")
    scenario = load_scenario(args.scenario)  # a bad one is reported before the ledger is touched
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
    out.print(table2(c))
    out.print(table3(c))
    out.print(f"violations on the real plant: {p.count('clamp') + p.count('output-bound')}, "
              f"faults: {p.count('fault')}, "
              f"handovers: {p.count('handover')}, fallbacks: {p.count('fallback')}, "
              f"restarts: {p.count('restart')}")
    for e in p.events:
        if e.kind in ("fault", "retired"):  # vendor text: never read as markup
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


def print_hosting(out: Console, hosting: dict[str, str]) -> None:
    """How the vendors ran, anything short of fully isolated marked."""
    hosted = sorted(set(hosting.values()) - {"site"})
    marks = {"in-process": "[bold red](DEBUG: not sandboxed)[/]",
             "unisolated": "[bold red](DEVELOPMENT, --allow-unisolated: no bubblewrap)[/]",
             "rlimits-only": "[bold yellow](no cgroup: wall-clock budget, rlimits only)[/]"}
    out.print(f"vendors ran {', '.join(hosted) or 'nowhere'}"
              + "".join(f"  {marks[h]}" for h in hosted if h in marks))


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


def trust_store(args: argparse.Namespace) -> TrustStore:
    """``--trust-dir DIR``, else the default trust store (docs/trust.md)."""
    return TrustStore.load(Path(args.trust_dir) if args.trust_dir else None)


def cmd_keys_new(args: argparse.Namespace) -> int:
    out = Path(args.out)
    pub = new_key(args.vendor, out)
    print(f"key {pub.key_id} for {args.vendor!r}: private key {out / (pub.key_id + '.key')} "
          f"(mode 0600, keep it secret), public key {out / (pub.key_id + '.pub.json')}")
    return 0


def cmd_sign(args: argparse.Namespace) -> int:
    path = Path(args.path)
    private = load_private(Path(args.key))
    if path.suffix == ".whl":
        written = sign_wheel(path, private, args.vendor, valid_days=args.days)
    else:
        written = sign_tree(path, private, args.vendor, valid_days=args.days)
    print(f"signed manifest written to {written} (key {key_id(private.public_key())}, "
          f"valid {args.days:g} days)")
    return 0


def cmd_trust(args: argparse.Namespace) -> int:
    store = trust_store(args)
    if args.action != "list" and not args.target:
        what = "KEYFILE" if args.action == "add" else "KEYID"
        raise CliError(f"trust {args.action} needs a {what}")
    if args.action == "add":
        key = store.add(Path(args.target))
        print(f"trusting key {key.key_id} of {key.vendor!r} in {store.path}")
    elif args.action == "revoke":
        store.revoke(args.target)
        print(f"key {args.target} revoked in {store.path}")
    else:
        t = Table(title=f"trust store {store.path}")
        for col in ("key id", "vendor", "source", "status"):
            t.add_column(col)
        for kid, key in sorted(store.trusted.items()):
            source = "demo (not for production)" if kid in store.demo else "trust store"
            t.add_row(kid, key.vendor, source, "REVOKED" if kid in store.revoked else "trusted")
        console().print(t)
    return 0


def cmd_vendors(args: argparse.Namespace) -> int:
    rows: list[dict[str, Any]] = []
    for st in check_installed(trust_store(args)):
        p, v = st.plugin, st.verdict
        rows.append({"name": p.name, "distribution": p.distribution, "version": p.version,
                     "entry_point": p.value, "vendor": v.vendor, "key_id": v.key_id,
                     "status": v.status, "reason": v.reason})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    t = Table(title="installed vendor plugins")
    for col in ("name", "distribution", "version", "key id", "status", "reason"):
        t.add_column(col)
    for r in rows:
        color = {"verified": "green", "unsigned": "yellow"}.get(r["status"], "red")
        t.add_row(r["name"], r["distribution"], r["version"], r["key_id"] or "-",
                  f"[{color}]{r['status']}[/]", r["reason"])
    console().print(t)
    return 0


def print_json(data: Any) -> None:
    """``data`` on standard output as indented JSON, non-ASCII text kept as it is."""
    print(json.dumps(data, indent=2, ensure_ascii=False))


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
            for h in view["horizons"]:
                for e in h["events"]:
                    if e["kind"] in ("fault", "retired", "fallback", "clamp", "output-bound"):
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


def cmd_new_vendor(args: argparse.Namespace) -> int:
    from cloudapc.conformance.template import new_vendor

    into = Path(args.dir)
    written = new_vendor(args.name, into, args.vendor)
    print(f"plugin {args.name!r} written to {into} ({len(written)} files). Next:\n"
          f"  cd {into} && python -m pytest        # the conformance kit, one test per check\n"
          f"  then sign and ship it: docs/vendor-guide.md")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    """The seed appendix's input/output controllability analysis (docs/analysis.md)."""
    from cloudapc.analysis import analysis_view, analyze, to_report, write_singular_values
    from cloudapc.model import get_plant

    try:
        result = analyze(get_plant(args.plant), rule=args.scaling)
    except np.linalg.LinAlgError:  # a ValueError too, but a bug here, not the user's mistake
        raise
    except ValueError as exc:  # an unknown plant, or bounds that leave no room to scale by
        raise CliError(str(exc)) from None
    plot_dir = writable_dir(Path(args.plot), "--plot") if args.plot else None
    view = to_report(result)
    if args.json:
        print_json(view.model_dump(mode="json"))
    else:
        console().print(analysis_view(view))
    if plot_dir is not None:
        path = write_singular_values(result, plot_dir)
        # with --json, standard output stays pure JSON
        print(f"figure written to {path}", file=sys.stderr if args.json else sys.stdout)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cloudapc-market",
        description="Competing advanced process control: run vendors' controllers against a "
                    "plant and hand the plant to the best.")
    sub = parser.add_subparsers(dest="command", required=True)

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

    k = sub.add_parser("keys", help="vendor signing keys").add_subparsers(dest="keys",
                                                                          required=True)
    kn = k.add_parser("new", help="make an Ed25519 key pair")
    kn.add_argument("--vendor", required=True)
    kn.add_argument("--out", required=True, metavar="DIR")
    kn.set_defaults(func=cmd_keys_new)

    sg = sub.add_parser("sign", help="write a signed manifest into a plugin's source tree")
    sg.add_argument("path", metavar="PATH")
    sg.add_argument("--key", required=True, metavar="KEY", help="the private key file")
    sg.add_argument("--vendor", required=True, help="the vendor name the key belongs to")
    sg.add_argument("--days", type=float, default=365.0, help="validity (default 365)")
    sg.set_defaults(func=cmd_sign)

    tr = sub.add_parser("trust", help="the site's trusted vendor keys")
    tr.add_argument("action", choices=("add", "list", "revoke"))
    tr.add_argument("target", nargs="?", metavar="KEYFILE|KEYID")
    tr.add_argument("--trust-dir", metavar="DIR")
    tr.set_defaults(func=cmd_trust)

    vd = sub.add_parser("vendors", help="installed plugins and their signature status")
    vd.add_argument("--json", action="store_true")
    vd.add_argument("--trust-dir", metavar="DIR")
    vd.set_defaults(func=cmd_vendors)

    nv = sub.add_parser("new-vendor", help="write a plugin distribution to start from")
    nv.add_argument("name", metavar="NAME", help="the plugin's entry-point name, e.g. acme-mpc")
    nv.add_argument("--dir", required=True, metavar="DIR", help="a new or empty folder")
    nv.add_argument("--vendor", help="the vendor's name (default from NAME)")
    nv.set_defaults(func=cmd_new_vendor)

    an = sub.add_parser("analyze", help="input/output controllability analysis of a plant "
                                        "(the seed's appendix)")
    an.add_argument("--plant", default="surge-tank", help="an embedded plant (default "
                                                          "surge-tank)")
    an.add_argument("--json", action="store_true", help="print the figures as JSON instead")
    an.add_argument("--plot", metavar="DIR", help="write singular_values.png into this folder")
    # the same names as cloudapc.analysis.SCALING_RULES (not imported: keeps startup light)
    an.add_argument("--scaling", choices=("directional", "literal"), default="directional",
                    help="input scaling: the room each input has in the direction rejecting "
                         "the disturbance needs (default, the seed's figures), or the smaller "
                         "room (the seed's words read literally)")
    an.set_defaults(func=cmd_analyze)

    b = sub.add_parser("bench", help="time every controller's step and the default compete")
    b.add_argument("--scenario", metavar="FILE")
    b.add_argument("--controllers", metavar="A,B")
    b.add_argument("--repeat", type=int, default=3, help="compete runs to take the median of")
    b.add_argument("--json", metavar="FILE", help="write the figures as JSON here")
    b.set_defaults(func=cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UnknownPlugin as exc:
        print(f"cloudapc-market: error: {exc.args[0]}", file=sys.stderr)
        return 2
    except (CliError, ScenarioError, SessionError, SigningError, LedgerError, KitError,
            OSError) as exc:
        print(f"cloudapc-market: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cloudapc-market: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
