"""The site's price ceiling and minimum rating in a real run: a vendor over the one or under the
other is never eligible and never wins, the score rows say why, and only vendors that drove the
real plant are paid, for the time they drove it."""

from __future__ import annotations

from pathlib import Path

import pytest

from cloudapc.ledger import Ledger, VendorEntry
from cloudapc.runtime import Competition, HorizonRecord, Hosting, compete
from cloudapc.scenarios import Scenario, load_scenario
from cloudapc.selector import Score

DATA = Path(__file__).parents[1] / "data"


def _scenario(tmp_path: Path, selector: str = "") -> Scenario:
    """1.5 h in six horizons of 0.25 h: six decisions, with the short scenario's upsets."""
    text = (DATA / "short.toml").read_text()
    text = text.replace("duration_h = 1.0", "duration_h = 1.5").replace(
        "horizon_h = 0.5", "horizon_h = 0.25")
    path = tmp_path / "six.toml"
    path.write_text(text + ("\n[selector]\n" + selector if selector else ""))
    return load_scenario(path)


def _compete(scenario: Scenario, ledger: Ledger) -> Competition:
    return compete(scenario, alone=False, hosting=Hosting(in_process=True), ledger=ledger)


def _winners(c: Competition) -> set[str]:
    return {h.winner for h in c.platform.horizons}


@pytest.fixture(scope="module")
def free_ledger(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("free") / "l.db"


@pytest.fixture(scope="module")
def unrestricted(free_ledger: Path) -> Competition:
    with Ledger(free_ledger) as led:
        return _compete(_scenario(free_ledger.parent), led)


def test_without_limits_the_dear_vendors_win(unrestricted: Competition) -> None:
    # so the limits below have something to stop
    assert _winners(unrestricted) & {"lmpc", "nmpc"}


def test_a_vendor_over_the_price_ceiling_never_wins(tmp_path: Path,
                                                    unrestricted: Competition) -> None:
    with Ledger(tmp_path / "l.db") as led:
        c = _compete(_scenario(tmp_path, "max_price = 4.0"), led)  # lmpc 5/h, nmpc 8/h
        assert _winners(c) <= {"local-pi", "inverse"}
        assert not set(c.platform.active) & {"lmpc", "nmpc"}
        for h in c.platform.horizons:
            for name in ("lmpc", "nmpc"):
                assert not h.scores[name].eligible
                assert "above the site's ceiling 4/h" in h.scores[name].reason
            assert h.scores["inverse"].eligible
        rows = led.rows("SELECT vendor, eligible, reason FROM scores WHERE vendor IN "
                        "('lmpc', 'nmpc')")
        assert len(rows) == 12 and not any(r["eligible"] for r in rows)
        assert all("ceiling" in r["reason"] for r in rows)
        assert {r["vendor"] for r in led.rows("SELECT vendor FROM payments")} <= {"inverse"}


def _bad_history(led: Ledger, scenario: Scenario, names: tuple[str, ...], n: int) -> None:
    """``n`` horizons in which each of ``names`` broke a rate limit in shadow."""
    rec = led.begin_run(scenario, [VendorEntry(name=x, signature_status="verified")
                                   for x in names])
    for i in range(n):
        scores = {x: Score(x, 1.0, 0.0, 0.0, 3, (), False, "3 violation(s)") for x in names}
        rec.horizon(HorizonRecord(i, 0.25 * i, 0.25 * (i + 1), "local-pi", scores, "local-pi"),
                    [], [], {})
    rec.end("finished")


def test_a_vendor_under_the_minimum_rating_never_wins(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, "min_rating = 0.45")
    with Ledger(tmp_path / "l.db") as led:
        _bad_history(led, scenario, ("lmpc", "nmpc"), 3)  # rating 5 / 13 = 0.385
        before = led.histories()
        assert before["lmpc"].rating == pytest.approx(5 / 13)
        c = _compete(scenario, led)
        assert _winners(c) <= {"local-pi", "inverse"}
        assert "inverse" in _winners(c)  # a new vendor (0.5) is welcome
        for h in c.platform.horizons:
            for name in ("lmpc", "nmpc"):
                assert "rating 0.385 below the site's minimum 0.45" in h.scores[name].reason
        rows = led.rows("SELECT vendor, rating, eligible FROM scores WHERE run_id = ?",
                        [c.run_id])
        assert {r["vendor"]: r["rating"] for r in rows if r["vendor"] == "local-pi"} == {
            "local-pi": None}  # the site's fallback is never held to the minimum
        assert all(not r["eligible"] for r in rows if r["vendor"] in ("lmpc", "nmpc"))


def test_payments_are_for_the_time_in_control_only(unrestricted: Competition,
                                                   free_ledger: Path) -> None:
    p = unrestricted.platform
    dt = p.scenario.model.dt
    Ne = p.scenario.horizon_samples
    infos = {"inverse": 2.0, "lmpc": 5.0, "nmpc": 8.0}
    expected = {}
    for h in range(len(p.horizons)):
        for name in set(p.active[h * Ne:(h + 1) * Ne]) - {"local-pi"}:
            hours = p.active[h * Ne:(h + 1) * Ne].count(name) * dt
            expected[(h, name)] = (hours, infos[name] * hours)
    assert expected  # someone was paid
    with Ledger(free_ledger, readonly=True) as led:
        rows = led.rows("SELECT horizon, vendor, hours, amount, currency FROM payments "
                        "WHERE run_id = ?", [unrestricted.run_id])
    got = {(r["horizon"], r["vendor"]): (r["hours"], r["amount"]) for r in rows}
    assert got.keys() == expected.keys()
    for key, (hours, amount) in expected.items():
        assert got[key] == pytest.approx((hours, amount))
    assert {r["currency"] for r in rows} == {"USD"}


def test_a_price_in_another_currency_is_not_compared() -> None:
    from cloudapc.indices import IndexAccumulator
    from cloudapc.selector import Policy, score

    acc = IndexAccumulator((1.0,), (0.0,))
    site = Policy(max_price=10.0, currency="USD")
    assert not score("x", acc, 5.0, 0.5, site, currency="JPY").eligible
    assert "prices in JPY; the site pays in USD" in score("x", acc, 5.0, 0.5, site,
                                                         currency="JPY").reason
    assert score("x", acc, 5.0, 0.5, site, currency="USD").eligible
    assert score("x", acc, 5.0, 0.5, Policy(), currency="JPY").eligible  # price not counted


def test_by_rating_the_best_rated_vendor_holds_the_first_horizon(tmp_path: Path,
                                                                  unrestricted: Competition
                                                                  ) -> None:
    """``[selector] first = "rating"``: with a record in the ledger, the vendor rated best above
    a new vendor's takes the plant at the first sample, bumplessly from the nominal input;
    with no record (a fresh ledger) the local PI holds it, as in the seed."""
    rated = _scenario(tmp_path, 'first = "rating"')
    with Ledger(tmp_path / "fresh.db") as led:
        fresh = _compete(rated, led)
    assert fresh.platform.active[0] == "local-pi"
    history = tmp_path / "history.db"
    with Ledger(history) as led:
        _compete(_scenario(tmp_path), led)
        ratings = {n: h.rating for n, h in led.histories().items()}
        c = _compete(rated, led)
    best = max((n for n in ratings if n != "local-pi"), key=ratings.__getitem__)
    assert ratings[best] > 0.5
    assert c.platform.active[0] == best and c.platform.horizons[0].active == best
    assert c.platform.events[0].kind != "fallback"
    assert c.platform.sse_total < unrestricted.platform.sse_total
