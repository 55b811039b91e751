"""The first horizon by prediction (``[selector] first = "predict"``, docs/selection.md): the
controller ``--predict`` ranks first on the scenario's plan takes the plant at k = 0, and the
prediction, run on copies of the controllers, leaves the live ones as they were."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cloudapc.ledger import RatingBook
from cloudapc.predict.first import first_by_prediction
from cloudapc.runtime import close_sessions, open_sessions, run, scenario_spec
from cloudapc.scenarios import parse_scenario
from cloudapc.site import LOCAL_PI_NAME

SHORT = Path(__file__).resolve().parents[1] / "data" / "short.toml"


def test_the_predicted_first_takes_the_plant_and_the_live_controllers_are_untouched() -> None:
    sc = parse_scenario(SHORT.read_text() + '\n[selector]\nfirst = "predict"\noracle = false\n')
    sessions = open_sessions(["inverse", "lmpc", "nmpc"], scenario_spec(sc))
    try:
        first, left_out = first_by_prediction(sc, sessions, RatingBook())
        assert left_out == {} and first in ("lmpc", "nmpc")  # the MPCs lead the ranking
        after = run(sc, sessions, first)
    finally:
        close_sessions(sessions)
    fresh = open_sessions(["inverse", "lmpc", "nmpc"], scenario_spec(sc))
    try:
        direct = run(sc, fresh, first)  # the same start, without a prediction before it
    finally:
        close_sessions(fresh)
    assert after.active[0] == first != LOCAL_PI_NAME
    for a, b in ((after.y, direct.y), (after.u, direct.u)):
        assert np.array_equal(a, b)
