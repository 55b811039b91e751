"""What a command's process needs before anything else: the one-line error and the type of the
sub-command table. Imports nothing of the platform, so that the site's process
(``cloudapc-site``, ``site.py``) can share them without the cloud's commands."""

from __future__ import annotations

import argparse
from typing import TypeAlias

# what ``ArgumentParser.add_subparsers()`` returns; argparse names its type only privately
Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


class CliError(Exception):
    """An expected failure: printed as one line, exit status 2."""
