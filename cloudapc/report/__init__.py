"""Tables, figures and the JSON report of a competition."""

from cloudapc.report.figures import write_figures
from cloudapc.report.summary import report
from cloudapc.report.tables import calibration_line, table2, table3

__all__ = ["calibration_line", "report", "table2", "table3", "write_figures"]
