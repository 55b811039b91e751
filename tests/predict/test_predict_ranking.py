"""The ranking rule: the selector's index over the whole trace, with the policy's price term
and eligibility, on each controller's own loop on the nominal model. Controllers in process
here (the policy does not depend on the hosting; the sandboxed runs are in test_predict_cli)."""

from __future__ import annotations

import numpy as np
import pytest
from predict_support import in_process, short_plan

from cloudapc.ledger import History, RatingBook
from cloudapc.market import InProcessSession, find_plugin
from cloudapc.predict import Prediction, predict, simulate
from cloudapc.protocol import Controller, ControllerInfo
from cloudapc.runtime import close_sessions, open_sessions, run, scenario_spec
from cloudapc.site import LOCAL_PI_NAME, LocalPI

VENDORS = ["inverse", "lmpc"]  # quick in process; nmpc runs in the sandboxed tests
FAULT_K = 60


@pytest.fixture(scope="module")
def unpriced() -> Prediction:
    return predict(short_plan(), VENDORS, hosting=in_process())


def test_the_ranking_is_each_controller_alone_on_the_nominal_model(unpriced: Prediction) -> None:
    """The indices computed apart: each controller alone (``run``, its ``step`` verb driving a
    simulated plant without mismatch), the index summed from that run's own r and y."""
    p = unpriced
    s = p.scenario
    W_e, Ne = np.asarray(s.W_e), s.horizon_samples
    for name in [LOCAL_PI_NAME, *VENDORS]:
        sessions = open_sessions([name], scenario_spec(s), in_process())
        try:
            alone = run(s, sessions, initial=name, compete=False)
        finally:
            close_sessions(sessions)
        assert p.entry(name).score.total == pytest.approx(alone.sse_total, rel=1e-9)
        np.testing.assert_allclose(p.y[name], alone.y, rtol=1e-9)
        np.testing.assert_allclose(p.u[name], alone.u, rtol=1e-9)
        e2 = (alone.r[1:] - alone.y[1:]) ** 2 @ W_e  # sample k + 1 closes sample k's step
        for h in p.horizons:
            assert h.scores[name].total == pytest.approx(
                e2[h.index * Ne:(h.index + 1) * Ne].sum(), rel=1e-9)
    totals = [e.score.total for e in p.ranking]
    assert totals == sorted(totals) and all(e.score.eligible for e in p.ranking)
    assert [e.rank for e in p.ranking] == [1, 2, 3]
    assert p.selected == p.ranking[0].controller == "lmpc"
    for h in p.horizons:
        assert h.winner == min(h.scores, key=lambda n: h.scores[n].total)
    assert sum(e.horizons_won for e in p.ranking) == len(p.horizons) == 2


def test_a_price_weight_changes_the_selection(unpriced: Prediction) -> None:
    index = {e.controller: e.score.total for e in unpriced.ranking}
    # just enough weight for inverse (2/h) to beat lmpc (5/h) over the hour, not the local PI
    w = 2.0 * (index["inverse"] - index["lmpc"]) / (5.0 - 2.0)
    assert index["inverse"] + 2.0 * w < index[LOCAL_PI_NAME]
    p = predict(short_plan(f"price_weight = {w!r}"), VENDORS, hosting=in_process())
    assert unpriced.selected == "lmpc" and p.selected == "inverse"
    for e in p.ranking:
        assert e.score.price_term == pytest.approx(w * e.price * 1.0)
        assert e.score.total == pytest.approx(index[e.controller] + w * e.price)
        for h in p.horizons:
            assert h.scores[e.controller].price_term == pytest.approx(w * e.price * 0.5)
    assert [e.controller for e in p.ranking] == ["inverse", "lmpc", LOCAL_PI_NAME]


def test_a_price_ceiling_makes_a_dearer_vendor_ineligible_however_good() -> None:
    p = predict(short_plan("max_price = 3.0"), VENDORS, hosting=in_process())
    lmpc = p.entry("lmpc")
    assert not lmpc.score.eligible
    assert lmpc.score.reason == "price 5/h above the site's ceiling 3/h"
    assert lmpc.score.total < p.entry("inverse").score.total  # the best index, all the same
    assert p.selected == "inverse" and p.ranking[-1].controller == "lmpc"
    assert lmpc.horizons_won == 0 and all(h.winner != "lmpc" for h in p.horizons)


def _sessions(*extra: tuple[str, type[Controller]], plan=None) -> list:  # type: ignore[no-untyped-def]
    plan = plan or short_plan()
    sessions = [InProcessSession(LOCAL_PI_NAME, LocalPI, 2, hosting="site"),
                InProcessSession("inverse", find_plugin("inverse"), 2)]
    sessions += [InProcessSession(name, cls, 2) for name, cls in extra]
    for s in sessions:
        s.start(scenario_spec(plan.scenario))
    return sessions


def test_ratings_below_the_minimum_and_another_currency_are_not_eligible() -> None:
    plan = short_plan("min_rating = 0.45")
    ratings = RatingBook({"inverse": History(horizons_flawed=10)})  # 5 / 20: 0.25
    p = simulate(plan, _sessions(plan=plan), ratings)
    assert p.entry("inverse").rating == pytest.approx(0.25)
    assert p.entry("inverse").score.reason == "rating 0.250 below the site's minimum 0.45"
    assert p.selected == LOCAL_PI_NAME and p.ranking[0].controller == LOCAL_PI_NAME
    plan = short_plan("price_weight = 1e-6\ncurrency = 'EUR'")
    p = simulate(plan, _sessions(plan=plan))
    assert p.entry("inverse").score.reason == "prices in USD; the site pays in EUR"
    assert p.selected == LOCAL_PI_NAME


class _Bad(Controller):
    """Holds the input until ``FAULT_K``, then ``bad``."""

    info = ControllerInfo(name="bad", version="0.0.1", vendor="Hostile Ltd", price=0.5)

    def init(self, spec):  # type: ignore[no-untyped-def]
        pass

    def bad(self, obs):  # type: ignore[no-untyped-def]
        raise RuntimeError("solver diverged")

    def shadow_step(self, obs):  # type: ignore[no-untyped-def]
        return list(obs.u_prev) if obs.k < FAULT_K else self.bad(obs)

    def step(self, obs):  # type: ignore[no-untyped-def]
        raise AssertionError("a prediction never steps a real plant")


class _NaN(_Bad):
    def bad(self, obs):  # type: ignore[no-untyped-def]
        return [float("nan"), obs.u_prev[1]]


class _Jumpy(_Bad):
    def bad(self, obs):  # type: ignore[no-untyped-def]
        return [v + 300.0 for v in obs.u_prev]  # far past the rate limit of 100 per sample


@pytest.mark.parametrize(("cls", "reason"), [
    (_Bad, "fault: crash: shadow_step raised RuntimeError: solver diverged"),
    (_NaN, "fault: non-finite: shadow_step returned a non-finite move"),
    (_Jumpy, "MV bound or rate-limit violation(s)"),
], ids=["crash", "non-finite", "rate-limit"])
def test_a_vendor_that_faults_or_violates_is_not_eligible(
        unpriced: Prediction, cls: type[_Bad], reason: str) -> None:
    p = simulate(short_plan(), _sessions(("bad", cls)))
    bad = p.entry("bad")
    assert not bad.score.eligible and reason in bad.score.reason, bad.score.reason
    assert p.ranking[-1].controller == "bad" and bad.horizons_won == 0
    assert all(not h.scores["bad"].eligible for h in p.horizons)
    np.testing.assert_array_equal(p.y["inverse"], unpriced.y["inverse"])  # the others run on
    assert p.selected == "inverse"
    if cls is _Jumpy:  # a clamp at every sample from FAULT_K on, and outputs out of bounds
        assert not p.faults and bad.score.violations >= 500 - FAULT_K
        return
    assert list(p.faults) == ["bad"] and p.faults["bad"][0] == pytest.approx(FAULT_K * 0.002)
    assert p.horizons[1].scores["bad"].reason == "fault: out since its fault at t = 0.120"
    assert np.all(p.u["bad"][FAULT_K:] == p.u["bad"][FAULT_K - 1])  # held from the fault on
