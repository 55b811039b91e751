"""``install``, ``uninstall`` and ``list``: the site's plugin store (cloudapc/market/store.py)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from rich.markup import escape
from rich.table import Table

from cloudapc.cli.common import CliError, Subparsers, console, print_json, trust_store
from cloudapc.market.discovery import ENV, PluginEntry, installed_plugins, store_dirs, stored
from cloudapc.market.store import StoreError, install_all, uninstall
from cloudapc.market.trust import TrustStore, check_plugin
from cloudapc.protocol import ENTRY_POINT_GROUP


def _use_store(args: argparse.Namespace) -> None:
    if args.store:  # for this command, and the checks it runs
        os.environ[ENV] = str(Path(args.store).resolve())


def _index(args: argparse.Namespace) -> list[str]:
    out = []
    if args.index_url:
        out += ["--index-url", args.index_url]
    for link in args.find_links or ():
        out += ["--find-links", link]
    if args.no_index:
        out.append("--no-index")
    return out


def cmd_install(args: argparse.Namespace) -> int:
    _use_store(args)
    trust = trust_store(args)
    out = console()
    try:  # every wheel checked before any is written
        done = install_all(args.wheels, trust, allow_unsigned=args.allow_unsigned,
                           index=_index(args))
    except StoreError as exc:
        raise CliError(str(exc)) from None
    for s in done:
        eps = sorted(ep.name for ep in s.dist.entry_points if ep.group == ENTRY_POINT_GROUP)
        out.print(f"installed {escape(s.distribution)} {escape(s.version)} "
                  f"({', '.join(map(escape, eps))}) into {escape(str(s.folder))}")
    return 0


def cmd_uninstall(args: argparse.Namespace) -> int:
    _use_store(args)
    gone = uninstall(args.name, args.version)
    if not gone:
        raise CliError(f"nothing named {args.name!r} is in the store ({store_dirs()[0]}); see "
                       f"`cloudapc-market list`")
    for folder in gone:
        console().print(f"removed {escape(str(folder))}")
    return 0


def _rows(trust: TrustStore) -> list[dict[str, Any]]:
    by_home: dict[str, list[PluginEntry]] = {}
    for p in installed_plugins():
        if p.home is not None:
            by_home.setdefault(p.home, []).append(p)
    rows = []
    for s in stored():
        plugins = by_home.get(str(s.folder), [])
        verdict = check_plugin(plugins[0], trust).verdict if plugins else None
        rows.append({"distribution": s.distribution, "version": s.version,
                     "plugins": [p.name for p in plugins], "folder": str(s.folder),
                     "signature": verdict.status if verdict else "no plugin",
                     "vendor": verdict.vendor if verdict else None})
    return rows


def cmd_list(args: argparse.Namespace) -> int:
    _use_store(args)
    rows = _rows(trust_store(args))
    if args.json:
        print_json(rows)
        return 0
    t = Table(title=f"the plugin store ({', '.join(map(str, store_dirs()))})")
    for col in ("plugins", "distribution", "version", "signature", "vendor", "folder"):
        t.add_column(col)
    for r in rows:
        color = {"verified": "green", "unsigned": "yellow"}.get(str(r["signature"]), "red")
        t.add_row(escape(", ".join(r["plugins"])),
                  escape(str(r["distribution"])), escape(str(r["version"])),
                  f"[{color}]{r['signature']}[/]", escape(str(r["vendor"] or "-")),
                  escape(str(r["folder"])))
    console().print(t if rows else "the plugin store is empty: `cloudapc-market install WHEEL`")
    return 0


def _store_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--store", metavar="DIR", help=f"the plugin store (default ${ENV}, else "
                                                  f"~/.local/share/cloudapc/plugins)")
    p.add_argument("--trust-dir", metavar="DIR")


def add_parsers(sub: Subparsers) -> None:
    """``install``, ``uninstall`` and ``list``."""
    ins = sub.add_parser("install", help="check a vendor's wheel and install it into the "
                                         "site's plugin store")
    ins.add_argument("wheels", nargs="+", metavar="WHEEL|NAME",
                     help="a wheel file, or a distribution name to fetch from the index")
    ins.add_argument("--allow-unsigned", action="store_true",
                     help="DEVELOPMENT: install a wheel no trusted key signed")
    ins.add_argument("--index-url", metavar="URL")
    ins.add_argument("--find-links", action="append", metavar="DIR|URL")
    ins.add_argument("--no-index", action="store_true")
    _store_option(ins)
    ins.set_defaults(func=cmd_install)

    un = sub.add_parser("uninstall", help="remove a plugin from the store")
    un.add_argument("name", metavar="NAME", help="its distribution or its plugin name")
    un.add_argument("--version", help="only this version (default every one)")
    _store_option(un)
    un.set_defaults(func=cmd_uninstall)

    ls = sub.add_parser("list", help="the plugins in the store")
    ls.add_argument("--json", action="store_true")
    _store_option(ls)
    ls.set_defaults(func=cmd_list)

