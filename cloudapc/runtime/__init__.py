"""The runtime: sessions started for a run (``sessions``), the competition loop sample by
sample (``loop``) with every controller's shadow loop (``shadows``) and the oracle that replays
each horizon on the true plant (``oracle``), what a run leaves behind (``records``), and a whole
competition with its admission and ledger (``competition``)."""

from cloudapc.model import output_bounds
from cloudapc.records import Event, HorizonRecord, OracleRecord
from cloudapc.runtime.admission import Admitted, admit_controllers, hosting_for
from cloudapc.runtime.arbiter import policy_of
from cloudapc.runtime.cloud import CloudLoop
from cloudapc.runtime.competition import Competition, compete
from cloudapc.runtime.loop import Progress, run
from cloudapc.runtime.records import RunResult
from cloudapc.runtime.sessions import (
    Hosting,
    close_sessions,
    controller_names,
    open_session_groups,
    open_sessions,
    scenario_spec,
    tick_budget,
)
from cloudapc.selector import shadow_move

__all__ = [
    "Admitted", "Competition", "Event", "HorizonRecord", "CloudLoop", "Hosting", "OracleRecord",
    "Progress", "RunResult",
    "admit_controllers", "close_sessions", "compete", "controller_names", "hosting_for",
    "open_session_groups", "open_sessions", "output_bounds", "policy_of", "run", "scenario_spec",
    "shadow_move", "tick_budget",
]
