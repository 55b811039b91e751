"""``plant serve``: a scenario's simulated plant on OPC UA (cloudapc/plant/server.py)."""

from __future__ import annotations

import argparse
import asyncio
import gc
import ipaddress
import math
import sys

from cloudapc.cli.common import CliError, Subparsers
from cloudapc.cli.errors import log_to_stderr
from cloudapc.scenarios import load_scenario


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def cmd_plant_serve(args: argparse.Namespace) -> int:
    if not _loopback(args.host) and not args.allow_insecure_network:
        raise CliError(f"plant serve --host {args.host}: the simulated plant speaks OPC UA "
                       f"without security; serve it on 127.0.0.1, or give "
                       f"--allow-insecure-network (DEVELOPMENT) to expose it")
    if args.speed is not None and not (args.speed > 0 and math.isfinite(args.speed)):
        raise CliError(f"plant serve --speed {args.speed}: give a positive number of times "
                       f"real time")
    if not 0 < args.port < 65536:
        raise CliError(f"plant serve --port {args.port}: a TCP port is 1 to 65535")
    from cloudapc.plant.server import PlantServer

    scenario = load_scenario(args.scenario)
    log_to_stderr("plant serve")  # asyncua's own lines (per request) only with --verbose
    pace = "stepped" if args.stepped else "realtime"
    try:
        server = PlantServer(scenario, args.host, args.port, pace,
                             1.0 if args.speed is None else args.speed, args.instances)
    except ValueError as exc:
        raise CliError(f"plant serve: {exc}") from None

    async def serve() -> None:
        try:
            await server.start()
        except OSError as exc:
            raise CliError(f"plant serve: cannot listen on {args.host}:{args.port}: {exc}"
                           ) from None
        how = "stepped: it advances when the site calls Step" if pace == "stepped" else (
            f"in real time x {server.speed:g}")
        copies = f"{args.instances} copies of " if args.instances > 1 else ""
        gc.collect()
        gc.freeze()  # what was made to start is kept: no collector pass over it mid-run
        print(f"serving {copies}the plant {scenario.plant} of {scenario.name} at {server.url} "
              f"({how}; {scenario.n_samples} samples)", flush=True)
        try:
            await server.run()
        finally:
            await server.stop()

    try:
        asyncio.run(serve())
    except KeyboardInterrupt:
        print("plant serve: stopped", file=sys.stderr)
    return 0


def add_parsers(sub: Subparsers) -> None:
    """``plant serve``."""
    p = sub.add_parser("plant", help="a simulated plant on OPC UA, for a site to connect to")
    psub = p.add_subparsers(dest="plant_command", required=True)
    s = psub.add_parser("serve", help="serve a scenario's simulated plant on OPC UA "
                                      "(docs/deployment.md)")
    s.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: the case study)")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default "
                                                       "127.0.0.1)")
    s.add_argument("--port", type=int, default=4840, help="TCP port (default 4840)")
    pace = s.add_mutually_exclusive_group()
    pace.add_argument("--stepped", action="store_true",
                      help="advance one sample when the site has written its move (a "
                           "deterministic run through real processes)")
    pace.add_argument("--speed", type=float, metavar="N",
                      help="real time, N times faster (default: real time, 7.2 s a sample "
                           "for the surge tank)")
    s.add_argument("--instances", type=int, default=1, metavar="N",
                   help="serve N copies of the plant, one a run: the platform's and each "
                        "controller alone's (default 1)")
    s.add_argument("--allow-insecure-network", action="store_true",
                   help="DEVELOPMENT: listen on a non-loopback address without OPC UA security")
    s.set_defaults(func=cmd_plant_serve)
