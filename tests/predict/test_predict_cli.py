"""``cloudapc-market compete --predict`` end to end: real sandboxes, the JSON report, the
ledger left without a run, the conformance admission, and the case study foretold."""

from __future__ import annotations

import json
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from predict_support import SHORT_TRACE, case_plan, cli

from cloudapc.ledger import Ledger
from cloudapc.predict import predict
from cloudapc.runtime import compete
from cloudapc.scenarios import load_scenario
from cloudapc.site import LOCAL_PI_NAME

ALL = [LOCAL_PI_NAME, "inverse", "lmpc", "nmpc"]


def test_predict_ranks_the_sandboxed_vendors_and_writes_json(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fresh = tmp_path / "default-ledger.db"  # the suite's default ledger may exist already
    monkeypatch.setenv("CLOUDAPC_LEDGER", str(fresh))
    scen = tmp_path / "ceiling.toml"
    scen.write_text("name = 'ceiling'\nduration_h = 1.0\nhorizon_h = 0.5\n"
                    "[selector]\nmax_price = 6.0\n")
    out = tmp_path / "prediction.json"
    p = cli("compete", "--predict", SHORT_TRACE, "--scenario", scen, "--skip-conformance",
            "--json", out)
    assert p.returncode == 0, p.stderr
    report = json.loads(out.read_text())
    assert {"ranking", "selected", "horizons", "trace", "scenario"} <= set(report)
    ranking = report["ranking"]
    assert sorted(r["controller"] for r in ranking) == sorted(ALL)
    for r in ranking:
        assert {"controller", "index", "eligible", "reason", "price"} <= set(r)
    eligible = [r for r in ranking if r["eligible"]]
    assert ranking[:len(eligible)] == eligible  # the eligible first, each part by index
    assert [r["index"] for r in eligible] == sorted(r["index"] for r in eligible)
    nmpc = next(r for r in ranking if r["controller"] == "nmpc")
    assert not nmpc["eligible"] and nmpc["reason"] == "price 8/h above the site's ceiling 6/h"
    assert report["selected"] == eligible[0]["controller"] == "lmpc"
    assert [r["hosting"] for r in ranking if r["controller"] != LOCAL_PI_NAME] == ["sandboxed"] * 3
    assert len(report["horizons"]) == 2
    for h in report["horizons"]:
        assert set(h["scores"]) == set(ALL) and h["scores"][h["winner"]]["eligible"]
        assert h["winner"] == min((n for n, s in h["scores"].items() if s["eligible"]),
                                  key=lambda n: h["scores"][n]["index"])
    assert sum(r["horizons_won"] for r in ranking) == 2
    assert "would select: lmpc" in p.stdout.splitlines()
    assert re.search(r"nmpc .*no: price 8/h above the site's ceiling 6/h", p.stdout), p.stdout
    assert "prediction" in p.stderr  # the progress bar
    assert not fresh.exists()  # nothing recorded, nothing created


def test_conformance_admission_is_recorded_but_the_prediction_is_not(tmp_path: Path) -> None:
    ledger = tmp_path / "ledger.db"
    out = tmp_path / "p.json"
    p = cli("compete", "--predict", SHORT_TRACE, "--controllers", "inverse", "--ledger", ledger,
            "--json", out)
    assert p.returncode == 0, p.stderr
    assert "admission: running the conformance kit's hard checks on inverse" in p.stderr
    report = json.loads(out.read_text())
    assert report["conformance"]["inverse"].startswith("checked now:")
    assert [r["controller"] for r in report["ranking"]] == ["inverse", LOCAL_PI_NAME]
    assert report["ranking"][0]["rating"] == 0.5  # no history: neutral
    with Ledger(ledger, readonly=True) as led:
        assert led.runs() == []
        assert [r["name"] for r in led.rows("SELECT name, passed FROM conformance")] == ["inverse"]
        assert led.rows("SELECT count(*) AS n FROM horizons")[0]["n"] == 0


def test_the_case_study_prediction_selects_what_the_platform_s_shadows_rank_best() -> None:
    """In a competition the selector runs every controller's shadow loop on the same nominal
    model, so its shadows met exactly this trace: the prediction foretells each of their
    horizon indices, and selects the controller whose shadows did best over the run."""
    with ThreadPoolExecutor(2) as pool:  # side by side, as compete runs its own runs
        predicted = pool.submit(predict, case_plan())
        c = pool.submit(compete, load_scenario(), alone=False).result()
        p = predicted.result()
    horizons = c.platform.horizons
    assert len(horizons) == len(p.horizons) == 12
    shadow_total = dict.fromkeys(ALL, 0.0)
    for ph, h in zip(p.horizons, horizons, strict=True):
        for name in ALL:
            assert ph.scores[name].total == pytest.approx(h.scores[name].total, rel=1e-9)
            shadow_total[name] += h.scores[name].total
    best = min(shadow_total, key=shadow_total.__getitem__)
    assert p.selected == best == "lmpc"
    assert [e.controller for e in p.ranking] == sorted(ALL, key=shadow_total.__getitem__)
    # and the platform's winner of every horizon (its incumbent's margin, 1e-6 of the index,
    # is far below the closest call of the trace, 1.6e-4 between lmpc and nmpc)
    assert [h.winner for h in p.horizons] == [h.winner for h in horizons]
    assert {e.controller: e.horizons_won for e in p.ranking} == {
        LOCAL_PI_NAME: 0, "inverse": 1, "lmpc": 6, "nmpc": 5}
