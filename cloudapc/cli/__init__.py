"""``cloudapc-market``: run competitions and benchmarks from the command line.

Every expected failure (a bad scenario, an unknown controller, an unwritable path) ends in one
line on stderr and exit status 2; a traceback means a bug.

One module per command group, each with its handlers and its options: ``compete`` (its
``--predict`` is ``cloudapc.predict.cli``), ``ledger`` (``ledger``, ``ratings``), ``vendor``
(``new-vendor``, ``keys``, ``sign``, ``trust``, ``vendors``), ``analyze``, ``bench`` (whose
measuring is ``cloudapc.bench``); what they share in ``common``; the parser and the entry point
in ``parser``.
"""

from cloudapc.cli.parser import build_parser, main

__all__ = ["build_parser", "main"]
