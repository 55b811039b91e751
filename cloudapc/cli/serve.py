"""``serve``: the cloud platform, a competition for each site that dials in over the link
(docs/deployment.md; the site's process is ``site.py``)."""

from __future__ import annotations

import argparse
import signal
import threading
from typing import Any

from cloudapc.cli.common import CliError, Subparsers, open_ledger, split_names
from cloudapc.cli.errors import log_to_stderr
from cloudapc.cli.hosting import sandbox_settings
from cloudapc.cli.site import identity
from cloudapc.link.certs import CLOUD_NAME, LinkKeyError, site_name
from cloudapc.scenarios import load_scenario


def cmd_serve(args: argparse.Namespace) -> int:
    from cloudapc.link.listener import CloudListener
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
    me = identity(args.keys, CLOUD_NAME)
    log_to_stderr("serve", args.verbose)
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
    """``serve``."""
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
