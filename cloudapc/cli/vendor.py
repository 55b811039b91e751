"""A vendor's plugin from a template to a trusted install: ``new-vendor``, ``keys new``,
``sign``; the site's side: ``trust`` (its trusted keys) and ``vendors`` (what is installed and
whether its signature holds). See docs/vendor-guide.md and docs/trust.md."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rich.markup import escape
from rich.table import Table

from cloudapc.cli.common import CliError, Subparsers, console, trust_store
from cloudapc.market.names import shown
from cloudapc.market.registry import registry
from cloudapc.market.shipping import sign
from cloudapc.market.signing import key_id, load_private, new_key
from cloudapc.market.trust import check_installed


def cmd_keys_new(args: argparse.Namespace) -> int:
    out = Path(args.out)
    pub = new_key(args.vendor, out)
    print(f"key {pub.key_id} for {args.vendor!r}: private key {out / (pub.key_id + '.key')} "
          f"(mode 0600, keep it secret), public key {out / (pub.key_id + '.pub.json')}")
    return 0


def cmd_sign(args: argparse.Namespace) -> int:
    private = load_private(Path(args.key))
    index = [*(["--no-index", "--find-links", args.wheelhouse] if args.wheelhouse else []),
             *(["--index-url", args.index_url] if args.index_url else []),
             *(a for link in args.find_links or () for a in ("--find-links", link))]
    shipped = sign(Path(args.path), private, args.vendor, args.days, index,
                   Path(args.out) if args.out else None)
    m = shipped.manifest
    reqs = ", ".join(f"{r.name} {r.version}" for r in m.requirements) or "none"
    print(f"signed {shipped.wheel} (key {key_id(private.public_key())}, valid {args.days:g} "
          f"days): {len(m.files)} files of {m.distribution} {m.version}, its entry points "
          f"{', '.join(e.name for e in m.entry_points)}, and its requirement wheels not the "
          f"platform's: {reqs}")
    if shipped.requirements:
        print(f"hand the site {shipped.wheel.parent}/ (the plugin's wheel and "
              f"{len(shipped.requirements)} requirement wheels beside it): `cloudapc-market "
              f"install {shipped.wheel}`")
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
    store = trust_store(args)
    # refused by the naming rules, or for a name another plugin claims too
    named = {(r.plugin.name, r.plugin.distribution, r.plugin.version): r.reason
             for r in registry(store).refused}
    for st in check_installed(store):
        p, v = st.plugin, st.verdict
        why = named.get((p.name, p.distribution, p.version))
        rows.append({"name": shown(p.name),
                     "distribution": p.distribution, "version": p.version,
                     "entry_point": p.value, "vendor": v.vendor, "key_id": v.key_id,
                     "status": "refused" if why else v.status, "reason": why or v.reason})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    t = Table(title="installed vendor plugins")
    for col in ("name", "distribution", "version", "key id", "status", "reason"):
        t.add_column(col)
    for r in rows:
        color = {"verified": "green", "unsigned": "yellow"}.get(r["status"], "red")
        t.add_row(escape(r["name"]), escape(r["distribution"]), escape(r["version"]),
                  r["key_id"] or "-", f"[{color}]{r['status']}[/]", escape(r["reason"]))
    console().print(t)
    return 0


def cmd_new_vendor(args: argparse.Namespace) -> int:
    from cloudapc.conformance.template import new_vendor

    into = Path(args.dir)
    written = new_vendor(args.name, into, args.vendor)
    print(f"plugin {args.name!r} written to {into} ({len(written)} files). Next:\n"
          f"  cd {into} && python -m pytest        # the conformance kit, one test per check\n"
          f"  then sign and ship it: docs/vendor-guide.md")
    return 0


def add_parsers(sub: Subparsers) -> None:
    """``keys new``, ``sign``, ``trust``, ``vendors`` and ``new-vendor``, in that order."""
    k = sub.add_parser("keys", help="vendor signing keys").add_subparsers(dest="keys",
                                                                          required=True)
    kn = k.add_parser("new", help="make an Ed25519 key pair")
    kn.add_argument("--vendor", required=True)
    kn.add_argument("--out", required=True, metavar="DIR")
    kn.set_defaults(func=cmd_keys_new)

    sg = sub.add_parser("sign", help="sign a plugin's wheel (built from its source tree if "
                                     "given one) with its whole closure")
    sg.add_argument("path", metavar="WHEEL|TREE")
    sg.add_argument("--key", required=True, metavar="KEY", help="the private key file")
    sg.add_argument("--vendor", required=True, help="the vendor name the key belongs to")
    sg.add_argument("--days", type=float, default=365.0, help="validity (default 365)")
    sg.add_argument("--out", metavar="DIR", help="where the signed wheel and its requirement "
                                                 "wheels go (default beside the wheel; a "
                                                 "tree's dist/)")
    sg.add_argument("--wheelhouse", metavar="DIR", help="resolve the requirements from this "
                                                        "folder of wheels only")
    sg.add_argument("--find-links", action="append", metavar="DIR|URL")
    sg.add_argument("--index-url", metavar="URL")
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
