"""``site`` and ``serve``: the site process at the plant and the cloud platform, two processes
joined by the link (docs/deployment.md)."""

from __future__ import annotations

import argparse
import gc
import json
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cloudapc.cli.common import CliError, Subparsers, open_ledger, split_names
from cloudapc.cli.compete import sandbox_settings
from cloudapc.link.certs import CLOUD_NAME, Identity, LinkKeyError, identity_in, site_name
from cloudapc.scenarios import Scenario, load_scenario
from cloudapc.selector import sse_per_output


def _identity(folder: str, cn: str) -> Identity:
    try:
        return identity_in(Path(folder), cn)
    except LinkKeyError as exc:
        raise CliError(str(exc)) from None


def cmd_site(args: argparse.Namespace) -> int:
    from cloudapc.link.channel import LinkDown, SiteLink
    from cloudapc.link.site import RemoteLink
    from cloudapc.site.loop import SiteLoop

    if args.deadline is not None and not (args.deadline > 0):
        raise CliError(f"site --deadline {args.deadline}: give a positive number of seconds")
    scenario = load_scenario(args.scenario)
    try:
        me = _identity(args.keys, site_name(args.name))
    except LinkKeyError as exc:
        raise CliError(str(exc)) from None
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format=f"site {args.name}: %(message)s")
    plant = _plant(args, scenario)
    deadline = args.deadline if args.deadline is not None else (
        30.0 if plant.pace == "stepped" else 0.5 * plant.period_s)
    pace: Literal["stepped", "realtime"] = "stepped" if plant.pace == "stepped" else "realtime"
    link = RemoteLink(SiteLink(args.cloud, me, args.name, scenario.name, alone=args.alone,
                               pace=pace), deadline, args.redial)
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
    return 0


def _plant(args: argparse.Namespace, scenario: Scenario) -> Any:
    """The plant ``--plant`` serves (``plant serve``), or the one ``--plant-map`` maps."""
    from cloudapc.site.mapped import (
        SECONDS,
        MappedGateway,
        MappingError,
        ReconnectingGateway,
        load_node_map,
    )
    from cloudapc.site.opcua import OpcUaGateway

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


def _summary(scenario: Scenario, site: Any, link: Any, plant: Any) -> dict[str, Any]:
    """The site's own record of the run: SSE on the plant, who drove it, what happened, and
    what each sample cost (the link's round trips, the plant's reads and writes)."""
    sse = sse_per_output(scenario.setpoint_samples()[1:], site.Y[1:])
    total = float(np.dot(sse, scenario.W_e))
    share = {n: site.active_log.count(n) / len(site.active_log)
             for n in dict.fromkeys(site.active_log)}
    kinds = [e.kind for e in site.events]
    line = (f"site: {len(site.active_log)} samples; SSE total {total:.4f}; in control: "
            + ", ".join(f"{n} {100 * s:.0f} %" for n, s in share.items())
            + f"; {kinds.count('fallback')} fallbacks, {link.losses} link losses")
    if plant.pace == "realtime":
        line += (f"; real time, {plant.period_s:g} s a sample: {plant.late} samples the plant "
                 f"got no move in, {len(plant.behind)} the site found it past")
    elif plant.pace == "site":
        unread = getattr(plant, "unread", [])
        line += (f"; the site's clock, {plant.period_s:g} s a sample: {len(plant.behind)} "
                 f"begun a sample late; the plant could not be read in {len(unread)} samples "
                 f"({getattr(plant, 'losses', 0)} losses), nothing written in them")
    return {"line": line, "pace": plant.pace, "period_s": plant.period_s,
            "unread": getattr(plant, "unread", []),
            "late": plant.late if plant.pace != "stepped" else 0, "behind": plant.behind,
            "round_ns": link.round_ns, "read_ns": plant.read_ns, "write_ns": plant.write_ns,
            "busy_s": plant.busy_s,
            "sse": sse.tolist(), "sse_total": total, "y": site.Y.tolist(),
            "u": site.U.tolist(), "active": site.active_log,
            "events": [[e.k, e.kind, e.controller, e.detail] for e in site.events]}


def cmd_serve(args: argparse.Namespace) -> int:
    from cloudapc.link.channel import CloudListener
    from cloudapc.runtime.serve import CloudService
    from cloudapc.runtime.sessions import Hosting

    scenario = load_scenario(args.scenario)
    sites = set(args.site or [])
    if not sites:
        raise CliError("serve: name the sites it serves with --site NAME (one each)")
    for name in sites:
        try:
            site_name(name)
        except LinkKeyError as exc:
            raise CliError(str(exc)) from None
    me = _identity(args.keys, CLOUD_NAME)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        stream=sys.stderr, format="serve: %(message)s")
    ledger = open_ledger(args)
    hosting = Hosting(in_process=args.in_process, sandbox=sandbox_settings(args, scenario))
    done = threading.Event()

    def finished(site: str, result: Any) -> None:
        print(f"site {site}: run finished, SSE total {result.sse_total:.4f} "
              f"({len(result.horizons)} horizons in the ledger {ledger.path})", flush=True)
        if args.once:
            done.set()

    service = CloudService(scenario, split_names(args.controllers), hosting, ledger, finished)
    try:
        listener = CloudListener(args.host, args.port, me, sites, service).start()
    except OSError as exc:
        raise CliError(f"serve: cannot listen on {args.host}:{args.port}: {exc}") from None
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    print(f"serving {', '.join(sorted(sites))} at wss://{args.host}:{listener.port} "
          f"({scenario.name})", flush=True)
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    finally:
        listener.close()
        service.close()
        ledger.close()
    return 0


def add_parsers(sub: Subparsers) -> None:
    """``site``, ``serve``."""
    s = sub.add_parser("site", help="the site process: the plant on OPC UA, its checks, "
                                    "safety layer and local PI, linked to the cloud")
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
    s.set_defaults(func=cmd_site)

    v = sub.add_parser("serve", help="the cloud platform: a competition for each site that "
                                     "dials in")
    v.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: the case study)")
    v.add_argument("--keys", required=True, metavar="DIR",
                   help="the folder with the cloud's key and the authority's certificate")
    v.add_argument("--site", action="append", metavar="NAME",
                   help="a site this cloud serves (repeat for each)")
    v.add_argument("--host", default="127.0.0.1", help="address to listen on")
    v.add_argument("--port", type=int, default=8443, help="TCP port (default 8443; 0: any)")
    v.add_argument("--controllers", metavar="A,B", help="controllers to run (default: all "
                                                        "installed)")
    v.add_argument("--ledger", metavar="FILE", help="ledger file (default: the per-user one)")
    v.add_argument("--in-process", action="store_true",
                   help="DEVELOPMENT: run vendor plugins in this process, without a sandbox")
    v.add_argument("--allow-unsigned", action="store_true",
                   help="DEVELOPMENT: also run plugins with no signed manifest")
    v.add_argument("--allow-unisolated", action="store_true",
                   help="DEVELOPMENT: run vendor plugins even where bubblewrap cannot isolate "
                        "them")
    v.add_argument("--trust-dir", metavar="DIR", help="the trust store (docs/trust.md)")
    v.add_argument("--log-dir", metavar="DIR", help="keep each sandboxed vendor's prints here")
    v.add_argument("--once", action="store_true", help="stop after the first finished run")
    v.add_argument("--verbose", action="store_true", help="log every run's start and end")
    v.set_defaults(func=cmd_serve)
