"""The parser of ``cloudapc-market``, assembled from the command groups, and its entry point,
which turns every expected failure into one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import cloudapc.cli.analyze as analyze
import cloudapc.cli.bench as bench
import cloudapc.cli.compete as compete
import cloudapc.cli.ledger as ledger
import cloudapc.cli.link as link
import cloudapc.cli.plant as plant
import cloudapc.cli.serve as serve
import cloudapc.cli.site as site
import cloudapc.cli.store as store
import cloudapc.cli.vendor as vendor
from cloudapc.cli.common import CliError
from cloudapc.conformance.kit import KitError
from cloudapc.ledger import LedgerError
from cloudapc.market import SessionError, UnknownPlugin
from cloudapc.market.discovery import StoreLocationError
from cloudapc.market.signing import SigningError
from cloudapc.scenarios import ScenarioError
from cloudapc.site.opcua import PlantLinkError


def build_parser() -> argparse.ArgumentParser:
    """Every command and its options; each group adds its own (``add_parsers``)."""
    parser = argparse.ArgumentParser(
        prog="cloudapc-market",
        description="Competing advanced process control: run vendors' controllers against a "
                    "plant and hand the plant to the best.")
    sub = parser.add_subparsers(dest="command", required=True)
    # in --help order
    for group in (compete, ledger, store, vendor, analyze, plant, site, serve, link, bench):
        group.add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command in ``argv`` (default ``sys.argv[1:]``) and return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UnknownPlugin as exc:
        print(f"cloudapc-market: error: {exc.args[0]}", file=sys.stderr)
        return 2
    except (CliError, ScenarioError, SessionError, SigningError, LedgerError, KitError,
            StoreLocationError, PlantLinkError, OSError) as exc:
        print(f"cloudapc-market: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cloudapc-market: interrupted", file=sys.stderr)
        return 130
