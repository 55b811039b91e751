"""The closed-loop figures at admission (issue 7): the bandwidth check measures every output's
step response, ``compete`` refuses a vendor below the plant's minimum bandwidth, and the ledger
keeps the figures with the outcome, so that a remembered pass still has them and one from
before they were kept is measured again."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from conformance_support import Site

from cloudapc.conformance import Loop, assess
from cloudapc.conformance.admission import admit
from cloudapc.conformance.guard import local_pi_loops
from cloudapc.conformance.kit import KIT_VERSION
from cloudapc.ledger import Ledger
from cloudapc.ledger import store as ledger_store
from cloudapc.ledger.migrations import MIGRATIONS
from cloudapc.market import SandboxSettings, find_plugin
from cloudapc.market.trust import Admission, TrustStore
from cloudapc.runtime import Hosting, compete
from cloudapc.scenarios import load_scenario

SHORT = Path(__file__).resolve().parents[1] / "data" / "short.toml"
#: the surge tank's tick deadline (1 % of 0.002 h), which admission holds latency to
DEADLINE_S = 0.072


def _loops(text: str) -> tuple[Loop, ...]:
    return tuple(Loop.from_json(item) for item in json.loads(text))


def test_compete_refuses_a_vendor_below_the_minimum_bandwidth(kit_site: Site,
                                                              tmp_path: Path) -> None:
    admission = Admission(TrustStore.load(kit_site.trust_dir), allow_unsigned=True)
    hosting = Hosting(sandbox=SandboxSettings(admission=admission))
    with Ledger(tmp_path / "l.db") as ledger:
        c = compete(load_scenario(SHORT), ["kitfix-sluggish"], alone=False, hosting=hosting,
                    ledger=ledger, conformance=True)
        (row,) = ledger.rows("SELECT name, passed, failed, loops FROM conformance")
        assert ledger.verify()[0].ok
    why = c.refused["kitfix-sluggish"]
    said = re.match(r"failed the conformance kit: bandwidth: too slow: the loop on v has a "
                    r"bandwidth of (\d+\.\d) rad/h", why)
    assert said and 8 < float(said[1]) < 12, why  # 10 rad/h on the nominal plant; drawn here
    for words in ("rad/h (1/t63 of a set-point step)", "the plant needs at least 20",
                  "can destabilise the plant", "tune for a faster response",
                  "run `cloudapc-conformance kitfix-sluggish --seed "):
        assert words in why, why
    assert c.platform.controllers == ["local-pi"]
    assert c.stability.ok and set(c.stability.loops) == {"local-pi"}  # the refused do not count
    # the figures of the refused vendor are kept too; admitted, it would fail the horizon guard
    assert row["passed"] == 0 and [f["check"] for f in json.loads(row["failed"])] == [
        "bandwidth"]
    loops = _loops(row["loops"])
    assert [lp.output for lp in loops] == ["v", "rho"] and loops[0].bandwidth < 20
    assert loops[0].settling is not None and loops[0].settling > 0.25, loops
    found = assess({"local-pi": local_pi_loops("surge-tank"), "kitfix-sluggish": loops},
                   horizon_h=0.5, min_dwell_h=0.0)
    assert not found.ok and "kitfix-sluggish on v settles in" in found.detail


def test_a_remembered_pass_keeps_its_figures_and_one_without_is_measured_again(
        admission: Admission, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "l.db"
    plugin = find_plugin("inverse")
    verdict = admission.check(plugin)
    assert verdict.ok and verdict.key_id
    # a ledger written before the figures were kept (schema 2), remembering a pass
    with monkeypatch.context() as before:
        before.setattr(ledger_store, "MIGRATIONS", MIGRATIONS[:2])
        before.setattr(ledger_store, "LATEST", 2)
        with Ledger(path) as old:
            old.record_conformance({
                "name": "inverse", "distribution": plugin.distribution,
                "version": plugin.version, "key_id": verdict.key_id, "plant": "surge-tank",
                "kit_version": KIT_VERSION, "deadline_s": DEADLINE_S, "passed": True,
                "failed": "[]",
                "counts": "{}", "seconds": 1.0})
    heard: list[list[str]] = []

    def again() -> tuple[str, tuple[Loop, ...]]:
        with Ledger(path) as ledger:  # migrated to the schema that keeps the figures
            (outcome,) = admit({"inverse": plugin}, {"inverse": verdict}, "surge-tank",
                               ledger, admission, heard.append, DEADLINE_S).values()
            assert outcome.passed, outcome.detail
            assert ledger.verify()[0].ok
        return outcome.detail, outcome.loops

    first, measured = again()
    assert heard == [["inverse"]] and first.startswith("checked now")  # measured again
    assert [lp.output for lp in measured] == ["v", "rho"]
    assert all(lp.bandwidth >= 20 and lp.settling is not None for lp in measured), measured
    second, remembered = again()
    assert heard == [["inverse"]], "a pass with its figures is not checked again"
    assert second.startswith("passed the hard checks on ")
    assert remembered == measured
    with Ledger(path, readonly=True) as ledger:
        rows = ledger.rows("SELECT passed, loops FROM conformance ORDER BY seq")
    assert [r["loops"] is None for r in rows] == [True, False]  # the old row as it was hashed
    assert _loops(rows[1]["loops"]) == measured
