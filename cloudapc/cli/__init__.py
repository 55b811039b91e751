"""``cloudapc-market``: run competitions and benchmarks from the command line.

Every expected failure (a bad scenario, an unknown controller, an unwritable path) ends in one
line on stderr and exit status 2; a traceback means a bug.

One module per command group, each with its handlers and its options: ``compete`` (its
``--predict`` is ``cloudapc.predict.cli``), ``ledger`` (``ledger``, ``ratings``), ``vendor``
(``new-vendor``, ``keys``, ``sign``, ``trust``, ``vendors``), ``analyze``, ``bench`` (whose
measuring is ``cloudapc.bench``); what they share in ``common``; the parser and the entry point
in ``parser``; the site's own entry point (``cloudapc-site``), which loads none of the others,
in ``site``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """``cloudapc-market``'s entry point (``parser.main``), imported only when called: the
    site's process (``cloudapc-site``, ``site.py``) imports this package without every other
    command group."""
    from cloudapc.cli.parser import main as run

    return run(argv)


def build_parser() -> argparse.ArgumentParser:
    from cloudapc.cli.parser import build_parser as build

    return build()


__all__ = ["build_parser", "main"]
