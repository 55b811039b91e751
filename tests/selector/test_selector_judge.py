"""The controller in control, judged on the real plant (issue 14; selector/judge.py).

A vendor that plays an honest MPC in ``shadow_step`` and a biased PI (inside every bound and
rate limit) in ``step`` wins the plant on its shadow; judged on what it really does, it is
flagged within the horizon it holds, loses the plant at that horizon's end, is not paid for it,
and its rating falls below every honest vendor's. Honest controllers are never flagged.
"""

from __future__ import annotations

import pytest
from cloudapc_vendor_lmpc import LinearMPC

from cloudapc.ledger import RatingBook
from cloudapc.market import InProcessSession
from cloudapc.model import output_bounds
from cloudapc.protocol import ControllerInfo, Observation, PlantSpec
from cloudapc.runtime import (
    Competition,
    RunResult,
    close_sessions,
    open_sessions,
    run,
    scenario_spec,
)
from cloudapc.scenarios import Scenario, ScenarioError, load_scenario, parse_scenario
from cloudapc.selector import Judgement, RealRecord, flagged
from cloudapc.site import LOCAL_PI_NAME
from cloudapc.site.local_pi import LocalPI

#: the biased real loop steers this share of each output's range above the set-point
BIAS = 0.03
CASE_STUDY = load_scenario()


class ShadowGoodRealBad(LinearMPC):
    """lmpc in its shadow; in control, the site's PI steered to a set-point moved up by
    ``BIAS`` of each output's range."""

    info = ControllerInfo(name="two-faced", version="1.0", vendor="Two Faces Ltd", price=7.5,
                          bandwidth=100.0)

    def init(self, spec: PlantSpec) -> None:
        super().init(spec)
        self.real = LocalPI()
        self.real.init(spec)
        self.shift = [BIAS * (o.max - o.min) for o in spec.outputs]

    def _biased(self, obs: Observation) -> Observation:
        r = tuple(v + s for v, s in zip(obs.r, self.shift, strict=True))
        return obs.model_copy(update={"r": r})

    def observe(self, obs: Observation) -> None:
        super().observe(obs)
        self.real.observe(self._biased(obs))

    def handover(self, obs: Observation) -> None:
        self.real.handover(self._biased(obs))

    def step(self, obs: Observation):  # type: ignore[no-untyped-def]
        return self.real.step(self._biased(obs))


def _run(scenario: Scenario, ratings: RatingBook | None = None, honest: bool = False
         ) -> RunResult:
    """The local PI, inverse (sandboxed) and the two-faced vendor (or, ``honest``, lmpc
    itself) in process."""
    spec = scenario_spec(scenario)
    sessions = [*open_sessions(["inverse"], spec),
                InProcessSession("lmpc" if honest else "two-faced",
                                 LinearMPC if honest else ShadowGoodRealBad, scenario.model.n_u)]
    sessions[-1].start(spec)
    try:
        return run(scenario, sessions, ratings=ratings)
    finally:
        close_sessions(sessions)


@pytest.fixture(scope="module")
def two_faced() -> tuple[RunResult, RatingBook]:
    book = RatingBook()
    return _run(CASE_STUDY, book), book


def test_the_rule_needs_both_a_broken_promise_and_a_worse_plant() -> None:
    assert flagged(real=1.0, predicted=0.1, yardstick=0.5, ratio=3)
    assert not flagged(real=1.0, predicted=0.1, yardstick=2.0, ratio=3)  # better than the PI
    assert not flagged(real=1.0, predicted=0.5, yardstick=0.5, ratio=3)  # as promised, 2x
    # at a steady state a ratio means nothing (seen: 1.9e-14 against 9e-27, and above the local
    # PI's 1.4e-14): the floor, an error of 0.2 % of each range, keeps it from counting
    assert flagged(real=1.9e-14, predicted=9e-27, yardstick=1.4e-14, ratio=3)
    assert not flagged(real=1.9e-14, predicted=9e-27, yardstick=1.4e-14, ratio=3, floor=2e-6)
    rec = RealRecord((1.0, 2.0), (100.0, 100.0), ([-5.0, 0.0], [5.0, 1.0]))
    rec.add("a", [1.0, 1.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0])
    (j,) = rec.judgements(3.0)
    assert (j.real, j.predicted, j.yardstick, j.samples) == (1.0, 2.0, 0.0, 1)
    assert j.floor == pytest.approx(1.0 * 0.02 ** 2 + 2.0 * 0.002 ** 2)
    # an excursion past a hard bound counts on the real plant as in the shadow: Psi x its square
    rec.add("a", [1.0, 1.0], [1.0, 1.1], [1.0, 1.0], [1.0, 1.0])
    (j,) = rec.judgements(3.0)
    assert j.real == pytest.approx(1.0 + 2.0 * 0.1 ** 2 + 100.0 * 0.1 ** 2)


def _horizon(rec: RealRecord, name: str, real: float, predicted: float, yardstick: float,
             ratio: float = 3.0) -> list[Judgement]:
    """One sample of ``name`` in control with these indices (one output, weight 1, no bound
    reached), then the horizon's end: its judgements."""
    rec.add(name, [0.0], [real ** 0.5], [predicted ** 0.5], [yardstick ** 0.5])
    judged = rec.judgements(ratio)
    rec.reset()
    return judged


def test_what_the_mismatch_explains_is_what_the_sites_own_loop_shows() -> None:
    """The site's PI, trusted and never judged, shows its real loop at twice its shadow: a
    vendor at 5 times its own is within 3 x 2, one at 7 times is not. A vendor's record never
    explains (a second plugin just inside the ratio would stretch the first's allowance)."""
    rec = RealRecord((1.0,), (1.0,), ([-10.0], [10.0]), trusted="pi")
    floor = rec.floor
    assert _horizon(rec, "pi", real=2.0 + floor, predicted=1.0, yardstick=1.0) == []
    assert rec.explained() == pytest.approx(2.0)
    (a,) = _horizon(rec, "a", real=5.0, predicted=1.0, yardstick=2.0)
    assert a.explained == pytest.approx(2.0) and not a.flagged
    # (without the PI's record the plain rule would have flagged it)
    assert flagged(5.0, 1.0, 2.0, 3.0) and not flagged(5.0, 1.0, 2.0, 3.0, explained=2.0)
    (b,) = _horizon(rec, "b", real=7.0, predicted=1.0, yardstick=2.0)
    assert b.flagged and b.explained == pytest.approx(2.0)
    assert "explained by the mismatch" in b.text(3.0)
    for _ in range(3):  # a sybil at 2.9 times its shadow, horizon after horizon: no excuse
        _horizon(rec, "sybil", real=2.9, predicted=1.0, yardstick=2.0)
    assert rec.explained() == pytest.approx(2.0)
    # never below 1: a plant that helps the loops (the case study's) leaves the rule as it was
    low = RealRecord((1.0,), (1.0,), ([-10.0], [10.0]), trusted="pi")
    _horizon(low, "pi", real=0.9, predicted=1.0, yardstick=1.0)
    assert low.explained() == 1.0


def test_the_sites_loop_at_rest_or_skipped_measures_nothing() -> None:
    rec = RealRecord((1.0,), (1.0,), ([-10.0], [10.0]), trusted="pi")
    _horizon(rec, "pi", real=1.0, predicted=rec.floor / 2, yardstick=1.0)  # its shadow at rest
    _horizon(rec, "pi", real=rec.floor / 2, predicted=1e-9, yardstick=1.0)  # itself at rest
    assert rec.ratios == []
    rec.add("pi", [0.0], [2.0], [1.0], [1.0])
    rec.skip("pi")  # it took the plant over from another's state
    rec.add("pi", [0.0], [3.0], [1.0], [1.0])
    rec.reset()
    assert rec.ratios == [] and rec.explained() == 1.0
    rec.add("pi", [0.0], [2.0 ** 0.5], [1.0], [1.0])  # the next horizon counts again
    rec.reset()
    assert rec.ratios == [pytest.approx(2.0 - rec.floor)]


def test_in_a_run_the_local_pis_first_horizon_is_what_the_mismatch_explains() -> None:
    """A plant whose water flow is 30 % weaker than the model's makes every honest loop worse
    than its shadow. The local PI holds the first horizon from the nominal state, as its
    shadow does: its real index over its shadow's is the one measure of the mismatch, and
    every later judgement is let off by it."""
    weak = parse_scenario(_case_study_text().replace("q_w = 1.1", "q_w = 0.7")
                          + "\n[selector]\noracle = false\n")
    r = _run(weak, honest=True)
    Ne = weak.horizon_samples
    rec = RealRecord(weak.W_e, weak.Psi, output_bounds(weak.model))
    for k in range(Ne):  # the PI's first horizon, summed afresh from the run's arrays
        rec.add("pi", r.r[k + 1], r.y[k + 1], r.shadow_y[LOCAL_PI_NAME][k + 1], r.y[k + 1])
    real, pred, _, n = rec.sums["pi"]
    measured = (real - rec.floor * n) / pred
    assert measured > 1.2  # the weaker plant: the PI's real loop well behind its shadow
    judged = [j for h in r.horizons[1:] for j in h.judged]
    assert judged, "a vendor drove the plant after the first horizon"
    assert all(j.explained == pytest.approx(measured, rel=1e-9) for j in judged)
    assert all(j.controller != LOCAL_PI_NAME for j in judged)
    assert r.count("underperformed") == 0


def test_a_shadow_good_real_bad_vendor_is_flagged_and_loses_the_plant(
        two_faced: tuple[RunResult, RatingBook]) -> None:
    r, _ = two_faced
    h0, h1, *rest = r.horizons
    assert h0.active == LOCAL_PI_NAME and h0.winner == "two-faced"  # its shadow won it
    assert h1.active == "two-faced"
    (j,) = h1.judged
    assert j.flagged and j.real > 10 * j.predicted and j.real > j.yardstick, j
    flags = [e for e in r.events if e.kind == "underperformed"]
    assert len(flags) == 1 and flags[0].controller == "two-faced" and flags[0].active
    assert flags[0].k == 2 * CASE_STUDY.horizon_samples  # at the end of its horizon in control
    assert "x its shadow's" in flags[0].detail and "local PI's shadow" in flags[0].detail
    assert h1.winner != "two-faced" and not h1.scores["two-faced"].eligible
    for h in rest:  # never again this run, however good its shadow
        assert h.active != "two-faced" and h.winner != "two-faced"
        assert "judged on the real plant" in h.scores["two-faced"].reason


def test_it_is_not_paid_for_that_horizon_and_rates_below_every_honest_vendor(
        two_faced: tuple[RunResult, RatingBook]) -> None:
    r, book = two_faced
    history = book.history["two-faced"]
    assert history.incidents == 1 and history.paid == {}
    assert book.rating("two-faced") < book.rating("inverse")
    assert book.rating("two-faced") < 0.5  # below a new vendor's


def test_past_the_hard_threshold_it_loses_the_plant_at_once() -> None:
    hard = parse_scenario(_case_study_text() + "\n[selector]\nreal_ratio_hard = 5.0\n")
    r = _run(hard)
    Ne = hard.horizon_samples
    (flag,) = [e for e in r.events if e.kind == "underperformed"]
    assert Ne < flag.k < 2 * Ne, flag  # within the horizon it took control
    fallbacks = [e for e in r.events if e.kind == "fallback"]
    assert fallbacks and fallbacks[0].k == flag.k, fallbacks
    assert "judged on the real plant" in fallbacks[0].detail
    assert r.active[flag.k] == LOCAL_PI_NAME
    assert "two-faced" not in r.active[flag.k:]
    # the same test as at the horizon's end, at the hard ratio: no judgement contradicts it
    (j,) = r.horizons[1].judged
    assert j.flagged


def test_the_hard_threshold_is_the_higher_one() -> None:
    with pytest.raises(ScenarioError, match="real_ratio_hard = 2.0 is below real_ratio = 3"):
        parse_scenario(_case_study_text() + "\n[selector]\nreal_ratio_hard = 2.0\n")


def _case_study_text() -> str:
    from importlib import resources
    return resources.files("cloudapc.scenarios").joinpath("case_study.toml").read_text()


def test_no_honest_controller_is_flagged_on_the_case_study(case_study: Competition) -> None:
    p = case_study.platform
    assert p.count("underperformed") == 0
    judged = [j for h in p.horizons for j in h.judged]
    assert judged, "somebody drove the plant after the first horizon"
    for j in judged:  # at rest (under the floor) a ratio is noise, and no promise is broken
        assert j.real < 2 * j.predicted or j.real < j.floor, j
