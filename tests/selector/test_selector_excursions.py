"""Selection when nobody is clean (issue 14; docs/ratings.md, "Selection"): an output past its
hard bound counts by how far and how long, in the index, weighted like the MPCs' slack penalty;
an MV violation still excludes; if nobody is eligible the least violating wins, the local PI
only if it really is the least violating."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cloudapc.indices import IndexAccumulator
from cloudapc.runtime import close_sessions, open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario
from cloudapc.selector import Policy, score, select
from cloudapc.site import LOCAL_PI_NAME

DENSITY_BOUND = Path(__file__).parents[1] / "data" / "density_bound.toml"


def test_an_excursion_enters_the_index_by_how_far_and_how_long() -> None:
    acc = IndexAccumulator((1.0, 1.0), (0.0, 0.0), Psi=(10.0, 1e7))
    acc.outside([5.0, 1.502], [0.0, 1.0], [17.0, 1.5])
    acc.outside([5.0, 1.501], [0.0, 1.0], [17.0, 1.5])
    acc.outside([-1.0, 1.4], [0.0, 1.0], [17.0, 1.5])
    assert acc.excursion == pytest.approx(1e7 * (0.002 ** 2 + 0.001 ** 2) + 10.0 * 1.0)
    assert acc.violations == 0
    s = score("x", acc, 0.0, 0.5, Policy())
    assert s.eligible and s.total == pytest.approx(acc.excursion)
    kit = IndexAccumulator((1.0, 1.0), (0.0, 0.0))  # no Psi: the kit's experiments
    kit.outside([5.0, 1.502], [0.0, 1.0], [17.0, 1.5])
    assert kit.violations == 1 and kit.excursion == 0.0
    kit.outside([math.nan, 1.4], [0.0, 1.0], [17.0, 1.5])  # a NaN is past any bound
    assert kit.violations == 2
    acc.outside([math.nan, 1.4], [0.0, 1.0], [17.0, 1.5])
    assert acc.excursion == math.inf


def _violating(name: str, violations: int, total: float, fault: str | None = None):  # type: ignore[no-untyped-def]
    acc = IndexAccumulator((1.0,), (0.0,), Psi=(1.0,))
    acc.error, acc.violations = total, violations
    if fault:
        acc.faults.append(fault)
    return score(name, acc, 0.0, 0.5, Policy())


def test_when_nobody_is_eligible_the_least_violating_wins() -> None:
    scores = {s.name: s for s in (_violating(LOCAL_PI_NAME, 3, 0.01), _violating("a", 1, 0.5),
                                  _violating("b", 1, 0.2), _violating("c", 0, 0.0, "crash"))}
    assert not any(s.eligible for s in scores.values())
    assert select(scores, LOCAL_PI_NAME, LOCAL_PI_NAME).winner == "b"  # fewest, then lowest
    # the local PI only if it really is the least violating
    scores[LOCAL_PI_NAME] = _violating(LOCAL_PI_NAME, 1, 0.1)
    assert select(scores, "a", LOCAL_PI_NAME).winner == LOCAL_PI_NAME
    # a fault bars even then; with every one barred, the plant goes to the fallback
    barred = {n: _violating(n, 0, 0.0, "timeout") for n in ("a", "b")}
    assert select(barred, "a", LOCAL_PI_NAME).winner == LOCAL_PI_NAME


def test_an_mpc_keeps_the_plant_when_every_controller_leaves_the_density_bound() -> None:
    """A density set-point of 1.45 t/m3 near its hard bound of 1.5 and then a feed step to
    1.70: every controller's shadow takes the density past the bound for a few samples. Before,
    each excursion was a violation, all four were ineligible and the plant went to the local
    PI, the worst of them; now the least excursion wins."""
    scenario = load_scenario(DENSITY_BOUND)
    sessions = open_sessions(["inverse", "lmpc", "nmpc"], scenario_spec(scenario))
    try:
        r = run(scenario, sessions)
    finally:
        close_sessions(sessions)
    h1 = r.horizons[1]
    assert all(s.excursion > 0 for s in h1.scores.values()), h1.scores
    assert all(s.eligible for s in h1.scores.values()), h1.scores
    least = min(h1.scores.values(), key=lambda s: s.excursion)
    assert h1.winner == least.name and h1.winner in ("lmpc", "nmpc")
    assert h1.scores[LOCAL_PI_NAME].excursion > 5 * least.excursion  # the worst by far
    assert all(name != LOCAL_PI_NAME for name in r.active[2 * scenario.horizon_samples:])
    assert r.count("output-bound") > 0  # the real plant left the bound too: reported
