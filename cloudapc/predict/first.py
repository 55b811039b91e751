"""The first horizon by prediction (``[selector] first = "predict"``, docs/selection.md): who
holds the plant before any horizon has been scored.

Every controller of the run is copied as it is at the start (the oracle's copy,
:meth:`~cloudapc.market.Session.park`: the sandbox host forks) and the copies run
``compete --predict``'s ranking (docs/predict.md) on the scenario's own plan, its set-points
and disturbance trace, on the nominal model. The controller ranked first takes the plant at
k = 0; the live controllers never see a tick of the prediction. In a simulation the plan's
disturbance is the one that will come: the prediction knows the future a site could only
forecast (docs/selection.md says what it gains there).
"""

from __future__ import annotations

from collections.abc import Sequence

from cloudapc.ledger import RatingBook
from cloudapc.market import Session
from cloudapc.predict.loop import simulate
from cloudapc.predict.trace import plan_prediction, trace_of
from cloudapc.runtime.sessions import tick_budget
from cloudapc.scenarios import Scenario
from cloudapc.site import LOCAL_PI_NAME


def first_by_prediction(scenario: Scenario, sessions: Sequence[Session], book: RatingBook
                        ) -> tuple[str, dict[str, str]]:
    """The controller the prediction ranks first, and the controllers left out of it (not
    copied: why). The local PI when it could not be copied itself."""
    budget = tick_budget(scenario)
    plan = plan_prediction(trace_of(scenario), scenario, f"the plan of {scenario.name}")
    left_out: dict[str, str] = {}
    copies = []
    for s in sessions:
        why = s.park(budget) or s.unpark(budget)
        if why is None:
            copies.append(s)
        else:
            left_out[s.name] = why
    try:
        if LOCAL_PI_NAME not in {s.name for s in copies}:
            return LOCAL_PI_NAME, left_out
        return simulate(plan, copies, ratings=book).selected, left_out
    finally:
        for s in copies:
            s.resume(budget)
