"""What every command shares: the console, the one-line error, checks that a path can be
written before a long run, the ledger and the trust store from the flags, JSON printing."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from rich.console import Console

from cloudapc.cli.errors import CliError as CliError
from cloudapc.cli.errors import Subparsers as Subparsers
from cloudapc.ledger import Ledger, default_path
from cloudapc.market.trust import TrustStore


def console() -> Console:
    """Standard output; at least 120 columns when it is not a terminal, so tables stay whole."""
    term = Console()
    return term if term.is_terminal else Console(width=max(term.width, 120))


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


def trust_store(args: argparse.Namespace) -> TrustStore:
    """``--trust-dir DIR``, else the default trust store (docs/trust.md)."""
    return TrustStore.load(Path(args.trust_dir) if args.trust_dir else None)


def print_json(data: Any) -> None:
    """``data`` on standard output as indented JSON, non-ASCII text kept as it is."""
    print(json.dumps(data, indent=2, ensure_ascii=False))
