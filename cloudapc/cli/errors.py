"""What a command's process needs before anything else: the one-line error and the type of the
sub-command table. Imports nothing of the platform, so that the site's process
(``cloudapc-site``, ``site.py``) can share them without the cloud's commands."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import TypeAlias

# what ``ArgumentParser.add_subparsers()`` returns; argparse names its type only privately
Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


class CliError(Exception):
    """An expected failure: printed as one line, exit status 2."""


def log_to_stderr(prefix: str, verbose: bool = False) -> None:
    """A long-running command's log on stderr, each line after ``prefix``: the platform's own
    warnings (and with ``verbose`` its notes); the libraries' own lines (asyncua, websockets)
    only with ``verbose``, so that no third-party warning stands between an operator and the
    command's one-line error."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{prefix}: %(message)s"))
    handler.addFilter(lambda r: verbose or r.name == "cloudapc" or r.name.startswith("cloudapc."))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.WARNING)
    logging.getLogger("cloudapc").setLevel(logging.INFO if verbose else logging.WARNING)
