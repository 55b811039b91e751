"""``cloudapc-market analyze``: the seed appendix's input/output controllability analysis of a
plant (docs/analysis.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from cloudapc.cli.common import CliError, Subparsers, console, print_json, writable_dir


def cmd_analyze(args: argparse.Namespace) -> int:
    """The seed appendix's input/output controllability analysis (docs/analysis.md)."""
    from cloudapc.analysis import analysis_view, analyze, to_report, write_singular_values
    from cloudapc.model import get_plant

    try:
        result = analyze(get_plant(args.plant), rule=args.scaling)
    except np.linalg.LinAlgError:  # a ValueError too, but a bug here, not the user's mistake
        raise
    except ValueError as exc:  # an unknown plant, or bounds that leave no room to scale by
        raise CliError(str(exc)) from None
    plot_dir = writable_dir(Path(args.plot), "--plot") if args.plot else None
    view = to_report(result)
    if args.json:
        print_json(view.model_dump(mode="json"))
    else:
        console().print(analysis_view(view))
    if plot_dir is not None:
        path = write_singular_values(result, plot_dir)
        # with --json, standard output stays pure JSON
        print(f"figure written to {path}", file=sys.stderr if args.json else sys.stdout)
    return 0


def add_parsers(sub: Subparsers) -> None:
    """``analyze``."""
    an = sub.add_parser("analyze", help="input/output controllability analysis of a plant "
                                        "(the seed's appendix)")
    an.add_argument("--plant", default="surge-tank", help="an embedded plant (default "
                                                          "surge-tank)")
    an.add_argument("--json", action="store_true", help="print the figures as JSON instead")
    an.add_argument("--plot", metavar="DIR", help="write singular_values.png into this folder")
    # the same names as cloudapc.analysis.SCALING_RULES (not imported: keeps startup light)
    an.add_argument("--scaling", choices=("directional", "literal"), default="directional",
                    help="input scaling: the room each input has in the direction rejecting "
                         "the disturbance needs (default, the seed's figures), or the smaller "
                         "room (the seed's words read literally)")
    an.set_defaults(func=cmd_analyze)
