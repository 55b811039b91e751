"""``link authority`` and ``link issue``: the keys of the link between sites and the cloud
(cloudapc/link/certs.py, docs/deployment.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from cloudapc.cli.common import CliError, Subparsers, console
from cloudapc.link.certs import CLOUD_NAME, LinkKeyError, issue, make_authority, site_name


def cmd_link_authority(args: argparse.Namespace) -> int:
    try:
        me = make_authority(Path(args.dir))
    except LinkKeyError as exc:
        raise CliError(str(exc)) from None
    console().print(f"operator authority made: {me.cert} (certificate; copy it to every site "
                    f"and the cloud) and {me.key} (keep it offline: it signs every identity)")
    return 0


def cmd_link_issue(args: argparse.Namespace) -> int:
    if bool(args.site) == bool(args.cloud):
        raise CliError("link issue: give --site NAME or --cloud ADDRESS[,ADDRESS...]")
    try:
        if args.site:
            me = issue(Path(args.dir), site_name(args.site))
        else:
            addresses = tuple(a.strip() for a in args.cloud.split(",") if a.strip())
            me = issue(Path(args.dir), CLOUD_NAME, addresses)
    except LinkKeyError as exc:
        raise CliError(str(exc)) from None
    who = f"site {args.site}" if args.site else f"the cloud at {args.cloud}"
    console().print(f"{who}: certificate {me.cert}, private key {me.key} (owner-only); "
                    f"with the authority's certificate {me.ca}")
    return 0


def add_parsers(sub: Subparsers) -> None:
    """``link authority``, ``link issue``."""
    p = sub.add_parser("link", help="keys of the link between sites and the cloud")
    lsub = p.add_subparsers(dest="link_command", required=True)
    a = lsub.add_parser("authority", help="make the operator's certificate authority")
    a.add_argument("--dir", required=True, metavar="DIR", help="where to write ca.pem, ca.key")
    a.set_defaults(func=cmd_link_authority)
    i = lsub.add_parser("issue", help="a key and certificate for a site or the cloud, signed "
                                      "by the authority in --dir")
    i.add_argument("--dir", required=True, metavar="DIR", help="the authority's folder")
    i.add_argument("--site", metavar="NAME", help="a site's identity (site:NAME)")
    i.add_argument("--cloud", metavar="ADDRESSES",
                   help="the cloud's identity, for these host names or IP addresses")
    i.set_defaults(func=cmd_link_issue)
