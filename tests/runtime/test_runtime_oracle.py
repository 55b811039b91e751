"""The oracle (docs/oracle.md): every horizon replayed by each controller's copy on the true
plant, from the real plant's state at the horizon's start.

The copy of the controller that held the plant all horizon must replay exactly what it did on
the real plant; the live run must be the same with the oracle as without it; a controller that
cannot be copied is missing from the oracle, with its reason, and the agreement is then unknown.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cloudapc.ledger import Ledger
from cloudapc.ledger import views as ledger_views
from cloudapc.report import report
from cloudapc.runtime import Competition, Hosting, RunResult, close_sessions, open_sessions, run
from cloudapc.runtime.oracle import value
from cloudapc.scenarios import Scenario, load_scenario
from cloudapc.site import LOCAL_PI_NAME

SHORT = Path(__file__).parents[1] / "data" / "short.toml"
VENDORS = ["inverse", "lmpc", "nmpc"]


def _without_oracle(sc: Scenario) -> Scenario:
    return sc.model_copy(update={"selector": sc.selector.model_copy(update={"oracle": False})})


def _run(sc: Scenario, hosting: Hosting | None = None) -> RunResult:
    from cloudapc.runtime.sessions import scenario_spec

    sessions = open_sessions(VENDORS, scenario_spec(sc), hosting)
    try:
        return run(sc, sessions)
    finally:
        close_sessions(sessions)


def _check_replays(p: RunResult) -> None:
    """What every horizon's oracle must show when every controller could be copied."""
    Ne = p.scenario.horizon_samples
    for h in p.horizons:
        o = h.oracle
        assert o is not None and o.missing == {}, o
        assert set(o.scores) == set(p.controllers)
        assert all(s.faults == () for s in o.scores.values())
        ran = set(p.active[h.index * Ne:(h.index + 1) * Ne])
        if len(ran) == 1:  # held the plant all horizon: its copy did exactly that again
            (active,) = ran
            assert math.isclose(value(o.scores[active]), o.real, rel_tol=1e-9, abs_tol=1e-15)
        assert o.regret is not None and o.miss is not None
        assert math.isclose(o.regret, o.real - value(o.scores[o.winner]), abs_tol=1e-15)
        assert math.isclose(o.miss, value(o.scores[h.winner]) - value(o.scores[o.winner]),
                            abs_tol=1e-15)
        assert o.miss >= 0 or o.agrees  # the oracle's winner is its best, but for ties
        assert o.agrees == (h.winner == o.winner) or abs(o.miss) <= 1e-6 * value(
            o.scores[o.winner]) + 1e-12
    said = [h.oracle.agrees for h in p.horizons if h.oracle is not None]
    assert p.agreement == pytest.approx(sum(bool(a) for a in said) / len(said))
    assert p.regret == pytest.approx(sum(h.oracle.regret for h in p.horizons
                                         if h.oracle is not None and h.oracle.regret is not None))


def test_every_horizon_of_the_case_study_is_replayed_and_the_active_one_exactly(
        case_study: Competition) -> None:
    p = case_study.platform
    assert set(p.hosting.values()) == {"site", "sandboxed"}
    _check_replays(p)
    # the mandatory first horizon under the local PI is where the platform pays most
    first = p.horizons[0].oracle
    assert first is not None and first.regret is not None and p.regret is not None
    assert first.regret > 0.5 * p.regret
    # the local PI's copy on the true plant is the worst, as its shadow is
    assert all(first.scores[LOCAL_PI_NAME].total > s.total
               for n, s in first.scores.items() if n != LOCAL_PI_NAME)
    doc = report(case_study)
    assert doc["oracle"] == {"agreement": p.agreement, "regret": p.regret}
    assert doc["horizons"][0]["oracle"]["winner"] == first.winner
    json.dumps(doc)  # finite or not, it serialises


def test_the_live_run_is_the_same_with_the_oracle_as_without() -> None:
    sc = load_scenario(SHORT)
    on, off = _run(sc), _run(_without_oracle(sc))
    assert all(h.oracle is None for h in off.horizons)
    _check_replays(on)
    for a, b in ((on.y, off.y), (on.u, off.u), (on.y_site, off.y_site)):
        assert np.array_equal(a, b)
    assert on.active == off.active
    assert [{n: s.total for n, s in h.scores.items()} for h in on.horizons] == [
        {n: s.total for n, s in h.scores.items()} for h in off.horizons]
    assert [h.winner for h in on.horizons] == [h.winner for h in off.horizons]
    assert [(e.k, e.kind, e.controller) for e in on.events] == [
        (e.k, e.kind, e.controller) for e in off.events]


def test_a_controller_that_cannot_be_copied_in_process_is_missing_with_its_reason() -> None:
    p = _run(load_scenario(SHORT), Hosting(in_process=True))
    for h in p.horizons:
        o = h.oracle
        assert o is not None
        assert set(o.missing) == {"lmpc", "nmpc"}, o.missing  # solver handles: no deep copy
        assert all(why.startswith("cannot be copied in process") for why in o.missing.values())
        assert set(o.scores) == {LOCAL_PI_NAME, "inverse"}  # pure Python: copied
        if h.winner in o.missing:
            assert o.agrees is None and o.miss is None


def test_the_ledger_keeps_the_oracle_and_still_verifies(tmp_path: Path) -> None:
    from cloudapc.runtime import compete

    path = tmp_path / "ledger.db"
    with Ledger(path) as led:
        c = compete(load_scenario(SHORT), alone=False, ledger=led)
    with Ledger(path, readonly=True) as led:
        view = ledger_views.run(led)
        assert ledger_views.verify(led)["ok"], ledger_views.verify(led)
    p = c.platform
    assert view["oracle"]["agreement"] == pytest.approx(p.agreement)
    assert view["oracle"]["regret"] == pytest.approx(p.regret)
    for h, row in zip(p.horizons, view["horizons"], strict=True):
        o = h.oracle
        assert o is not None
        got = row["oracle"]
        assert got["winner"] == o.winner and got["agrees"] == o.agrees
        assert got["regret"] == pytest.approx(o.regret) and got["miss"] == pytest.approx(o.miss)
        assert {n: s["total"] for n, s in got["scores"].items()} == pytest.approx(
            {n: s.total for n, s in o.scores.items()})
        assert got["missing"] == o.missing
