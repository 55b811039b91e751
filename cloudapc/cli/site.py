"""The site process at the plant (docs/deployment.md): ``cloudapc-site``, and ``cloudapc-market
site``, which calls the same code. It reads the plant on OPC UA, checks every reading, runs the
safety layer and the local PI, and links to the cloud; the cloud's half is ``serve`` (``serve.py``).

The site's process imports nothing of the runtime, the market, the sandbox, the ledger, the
selector or the cloud's end of the link (``tests/site/test_site_imports.py`` holds that): what
writes to a plant carries no cloud inside it."""

from __future__ import annotations

import argparse
import gc
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cloudapc.cli.errors import CliError, Subparsers, log_to_stderr
from cloudapc.indices import sse_per_output
from cloudapc.link.certs import Identity, LinkKeyError, identity_in, site_name
from cloudapc.link.channel import LinkDown, SiteLink
from cloudapc.link.site import RemoteLink
from cloudapc.scenarios import Scenario, ScenarioError, load_scenario
from cloudapc.site.loop import SiteLoop
from cloudapc.site.mapped import (
    SECONDS,
    MappedGateway,
    MappingError,
    ReconnectingGateway,
    load_node_map,
)
from cloudapc.site.opcua import OpcUaGateway, PlantLinkError


def identity(folder: str, cn: str) -> Identity:
    """The identity ``cn`` in the keys folder ``folder``; a one-line error where it is not
    there (the site's and the cloud's commands alike)."""
    try:
        return identity_in(Path(folder), cn)
    except LinkKeyError as exc:
        raise CliError(str(exc)) from None


def cmd_site(args: argparse.Namespace) -> int:
    if args.deadline is not None and not (args.deadline > 0):
        raise CliError(f"site --deadline {args.deadline}: give a positive number of seconds")
    scenario = load_scenario(args.scenario)
    try:
        me = identity(args.keys, site_name(args.name))
    except LinkKeyError as exc:
        raise CliError(str(exc)) from None
    log_to_stderr(f"site {args.name}", args.verbose)
    plant = _plant(args, scenario)
    deadline = args.deadline if args.deadline is not None else (
        30.0 if plant.pace == "stepped" else 0.5 * plant.period_s)
    pace: Literal["stepped", "realtime"] = "stepped" if plant.pace == "stepped" else "realtime"
    link = RemoteLink(SiteLink(args.cloud, me, args.name, scenario.name, alone=args.alone,
                               pace=pace), deadline, args.redial, last_k=scenario.n_samples,
                      end_wait_s=min(30.0, args.connect_timeout))
    try:
        link.connect(0, args.connect_timeout)
    except LinkDown as exc:
        plant.close()
        raise CliError(f"site: {exc} (the run starts with the cloud; it waited "
                       f"{args.connect_timeout:g} s)") from None
    err = Console(stderr=True)
    gc.collect()
    gc.freeze()  # what was made to start is kept: no collector pass over it mid-run
    try:
        site = SiteLoop(scenario, plant, link, u0=getattr(plant, "u_start", None))
        n = scenario.n_samples
        with Progress(TextColumn("site {task.fields[active]:>10}"), BarColumn(),
                      MofNCompleteColumn(), TimeElapsedColumn(), console=err) as bar:
            task = bar.add_task("site", total=n, active=site.active)
            for k in range(n):
                site.sample(k)
                if k % 50 == 0 or k == n - 1:
                    bar.update(task, completed=k + 1, active=site.active)
        site.finish()
        if link.kept and not link.flush(min(30.0, args.connect_timeout)):
            err.print(f"site: the cloud did not get the run's last {len(link.kept)} reports "
                      f"({link.why}): its ledger leaves the run unfinished")
        summary = _summary(scenario, site, link, plant)
    finally:
        plant.close()
        link.close()
    err.print(summary["line"])
    if args.out:
        Path(args.out).write_text(json.dumps(summary, indent=1), encoding="utf-8")
    if site.pace.alarms:  # the run was not kept in real time: not a clean run
        err.print(f"site: the run was not kept in real time: {len(site.pace.late)} of "
                  f"{scenario.n_samples} samples began late, the pace alarm raised "
                  f"{site.pace.alarms} times (a slower --speed, or a faster machine)")
        return PACE_LOST
    return 0


def _plant(args: argparse.Namespace, scenario: Scenario) -> Any:
    """The plant ``--plant`` serves (``plant serve``), or the one ``--plant-map`` maps."""
    model, measured = scenario.model, scenario.disturbance_measured
    if args.plant_map is None:
        if args.plant is None:
            raise CliError("site: give --plant URL (a plant `plant serve` serves) or "
                           "--plant-map FILE (any plant on OPC UA, docs/deployment.md)")
        if args.speed is not None:
            raise CliError("site --speed: the site's own clock is a mapped plant's "
                           "(--plant-map); a served plant keeps its own")
        return OpcUaGateway(args.plant, model, measured, args.instance, realtime=True)
    if args.instance:
        raise CliError("site --instance: copies are `plant serve`'s; a mapped plant is one")
    speed = 1.0 if args.speed is None else args.speed
    try:
        url, nodes = load_node_map(Path(args.plant_map), model, measured)
    except MappingError as exc:
        raise CliError(str(exc)) from None
    url = args.plant or url
    if url is None:
        raise CliError(f"site: {args.plant_map} names no url: give --plant URL")
    if not (speed > 0):
        raise CliError(f"site --speed {speed}: a positive number of times real time")
    period = model.dt * SECONDS[model.time_unit] / speed
    return ReconnectingGateway(lambda: MappedGateway(url, nodes, model, measured, period),
                               model, measured, args.redial)


#: the site's exit status for a run it could not keep in real time (the pace alarm)
PACE_LOST = 3


def _summary(scenario: Scenario, site: Any, link: Any, plant: Any) -> dict[str, Any]:
    """The site's own record of the run: SSE on the plant, who drove it, what happened, and
    what each sample cost (the link's round trips, the plant's reads and writes). The SSE
    counts the samples whose every output was read and trusted; those the site estimated are
    counted apart (``estimated``), and the estimates kept in ``y_estimated``."""
    seen = np.isfinite(site.record.Y[1:]).all(axis=1)
    sse = sse_per_output(scenario.setpoint_samples()[1:][seen], site.record.Y[1:][seen])
    total = float(np.dot(sse, scenario.W_e))
    estimated = int((~seen).sum())
    share = {n: site.record.active.count(n) / len(site.record.active)
             for n in dict.fromkeys(site.record.active)}
    kinds = [e.kind for e in site.record.events]
    counted = f" (of {int(seen.sum())} read samples; {estimated} estimated)" if estimated else ""
    line = (f"site: {len(site.record.active)} samples; SSE total {total:.4f}{counted}; in control: "
            + ", ".join(f"{n} {100 * s:.0f} %" for n, s in share.items())
            + f"; {kinds.count('fallback')} fallbacks, {link.losses} link losses")
    if plant.pace == "realtime":
        line += (f"; real time, {plant.period_s:g} s a sample: {plant.late} samples the plant "
                 f"got no move in, {len(plant.behind)} the site found it past, the pace alarm "
                 f"raised {site.pace.alarms} times")
    elif plant.pace == "site":
        unread = getattr(plant, "unread", [])
        line += (f"; the site's clock, {plant.period_s:g} s a sample: {len(plant.behind)} "
                 f"begun a sample late (the pace alarm raised {site.pace.alarms} times); the "
                 f"plant could not be read in {len(unread)} samples "
                 f"({getattr(plant, 'losses', 0)} losses), nothing written in them")
    return {"line": line, "pace": plant.pace, "period_s": plant.period_s,
            "unread": getattr(plant, "unread", []),
            "late": plant.late if plant.pace != "stepped" else 0, "behind": plant.behind,
            "pace_alarms": site.pace.alarms, "kept_pace": not site.pace.alarms,
            "round_ns": link.round_ns, "read_ns": plant.read_ns, "write_ns": plant.write_ns,
            "busy_s": plant.busy_s,
            "sse": sse.tolist(), "sse_total": total, "estimated": estimated,
            "y": site.record.Y.tolist(), "y_estimated": site.record.Y_estimated.tolist(),
            "u": site.record.U.tolist(), "active": site.record.active,
            "events": [[e.k, e.kind, e.controller, e.detail] for e in site.record.events]}


HELP = "the site process: the plant on OPC UA, its checks, safety layer and local PI, linked " \
       "to the cloud"


def add_parsers(sub: Subparsers) -> None:
    """``site``, a command of ``cloudapc-market``."""
    add_arguments(sub.add_parser("site", help=HELP))


def add_arguments(s: argparse.ArgumentParser) -> None:
    """The site's options, for ``cloudapc-site`` and ``cloudapc-market site`` alike."""
    s.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: the case study)")
    s.add_argument("--plant", metavar="URL", help="the plant's OPC UA server "
                   "(opc.tcp://host:port/path): one `plant serve` serves, stepped or in real "
                   "time; with --plant-map, any")
    s.add_argument("--plant-map", metavar="FILE",
                   help="where the plant's server keeps each signal (TOML, docs/deployment.md):"
                        " a real plant, paced by the site's own clock")
    s.add_argument("--speed", type=float, metavar="N",
                   help="with --plant-map: the site's clock N times faster than the plant's "
                        "sample time (testing on a simulated plant; default 1)")
    s.add_argument("--instance", type=int, default=0, metavar="I",
                   help="the copy of the plant to run on (default 0)")
    s.add_argument("--cloud", required=True, metavar="URL", help="the cloud (wss://host:port)")
    s.add_argument("--keys", required=True, metavar="DIR",
                   help="the folder with this site's key and the authority's certificate")
    s.add_argument("--name", required=True, help="this site's name (its certificate's)")
    s.add_argument("--alone", metavar="CONTROLLER",
                   help="run one controller alone (the seed's Table 2 rows)")
    s.add_argument("--deadline", type=float, metavar="S",
                   help="the watchdog: seconds to wait for each move (default 30 on a stepped "
                        "plant, half a sample in real time)")
    s.add_argument("--connect-timeout", type=float, default=120.0, metavar="S",
                   help="how long to wait for the cloud at the start (default 120)")
    s.add_argument("--redial", type=float, default=1.0, metavar="S",
                   help="seconds between redials of the cloud, and of a mapped plant, after "
                        "it was lost (default 1)")
    s.add_argument("--out", metavar="FILE", help="write the site's record of the run as JSON")
    s.add_argument("--verbose", action="store_true",
                   help="log the site's notes and the libraries' own lines (asyncua, websockets)")
    s.set_defaults(func=cmd_site)


def main(argv: Sequence[str] | None = None) -> int:
    """``cloudapc-site``: the site's process, with its one-line errors and exit status 2."""
    parser = argparse.ArgumentParser(prog="cloudapc-site", description=HELP)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_site(args)
    except (CliError, ScenarioError, PlantLinkError, OSError) as exc:
        print(f"cloudapc-site: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cloudapc-site: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
