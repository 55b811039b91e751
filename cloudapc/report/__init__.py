"""Tables, figures and the JSON report of a competition."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from cloudapc.report.summary import report
from cloudapc.report.tables import calibration_line, table2, table3

if TYPE_CHECKING:
    from cloudapc.runtime import Competition


def write_figures(c: Competition, directory: Path) -> list[Path]:
    """The figures as PNG (:func:`cloudapc.report.figures.write_figures`). Matplotlib is
    imported only here: half a second at every start of the command line otherwise."""
    from cloudapc.report import figures

    return figures.write_figures(c, directory)


__all__ = ["calibration_line", "report", "table2", "table3", "write_figures"]
