"""The plant on OPC UA (issue 15): ``cloudapc-market plant serve`` serves a scenario's simulated
plant in a process of its own on 127.0.0.1, and the platform runs on it through the site's
OPC UA gateway. Stepped, the run is the in-process simulation's to 1e-9 (the case study's first
two hours: ``conftest.py``)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from site_processes import ROOT, free_port, plant

from cloudapc.ledger import Ledger
from cloudapc.report import table2, table3
from cloudapc.runtime import Competition, compete
from cloudapc.scenarios import load_scenario
from cloudapc.site.opcua import OpcUaGateway, PlantLinkError

CASE_STUDY = load_scenario()


@pytest.fixture(scope="module")
def served(two_hours: tuple[Path, Competition]) -> Iterator[str]:
    """The plant of the case study's first two hours, stepped, a copy for the platform and one
    for each of the four controllers alone."""
    proc, url = plant("--stepped", "--instances", "5", "--scenario", str(two_hours[0]))
    yield url
    proc.terminate()
    proc.wait(timeout=30)


@pytest.fixture(scope="module")
def through_opcua(served: str, two_hours: tuple[Path, Competition]) -> Competition:
    """That competition on the plant served in another process."""
    scenario = load_scenario(two_hours[0])
    return compete(scenario, plants=lambda i: OpcUaGateway(
        served, scenario.model, scenario.disturbance_measured, i))


def test_a_stepped_run_through_opcua_is_the_simulations(
        through_opcua: Competition, two_hours: tuple[Path, Competition]) -> None:
    case_study = two_hours[1]
    a, b = through_opcua.platform, case_study.platform
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9)
    assert a.active == b.active and a.selected == b.selected
    assert [(e.k, e.kind, e.controller) for e in a.events] == [
        (e.k, e.kind, e.controller) for e in b.events]
    for ha, hb in zip(a.horizons, b.horizons, strict=True):
        assert ha.winner == hb.winner
        for name, s in hb.scores.items():
            assert ha.scores[name].total == pytest.approx(s.total, rel=1e-9, abs=1e-12)
        assert ha.oracle is not None and hb.oracle is not None
        assert ha.oracle.winner == hb.oracle.winner and ha.oracle.agrees == hb.oracle.agrees
    assert a.sse_total == pytest.approx(b.sse_total, rel=1e-9)
    assert set(through_opcua.alone) == set(case_study.alone)
    for name, r in case_study.alone.items():  # each controller alone on a copy of its own
        np.testing.assert_allclose(through_opcua.alone[name].y, r.y, rtol=0, atol=1e-9)
    # Tables 2 and 3 as printed, whole
    assert _text(table2(through_opcua)) == _text(table2(case_study))
    assert _text(table3(through_opcua)) == _text(table3(case_study))


def _text(renderable: object) -> str:
    from rich.console import Console

    console = Console(width=200, record=True, file=open("/dev/null", "w"))  # noqa: SIM115
    console.print(renderable)
    return console.export_text()


def test_a_plant_that_is_not_there_is_one_line() -> None:
    url = f"opc.tcp://127.0.0.1:{free_port()}/cloudapc"
    with pytest.raises(PlantLinkError, match="cannot reach the plant at opc.tcp://127.0.0.1"):
        OpcUaGateway(url, CASE_STUDY.model, True, timeout_s=2.0)
    for args, line in ((["--plant", url, "--no-alone"],
                        f"--plant {url}: cannot reach the plant at {url}"),):
        proc = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--no-ledger",
                               *args], cwd=ROOT, capture_output=True, text=True, timeout=120,
                              env={**os.environ, "COLUMNS": "500"})
        assert proc.returncode == 2
        assert proc.stderr.strip().splitlines()[-1].startswith(
            f"cloudapc-market: error: {line}"), proc.stderr


def test_a_plant_that_goes_away_ends_the_run_in_one_line_and_the_ledger_says_so(
        tmp_path: Path) -> None:
    short = ROOT / "tests" / "data" / "short.toml"
    proc, url = plant("--stepped", "--scenario", str(short))
    sc = load_scenario(short)

    def progress(label: str, k: int) -> None:
        if k == 100:  # the plant server dies between two samples
            proc.kill()
            proc.wait(timeout=30)

    try:
        with Ledger(tmp_path / "l.db") as led:
            with pytest.raises(PlantLinkError, match=f"the plant at {url} (did not answer|"
                                                      f"refused the move for sample 100)"):
                compete(sc, ["lmpc"], alone=False, ledger=led, progress=progress,
                        plants=lambda i: OpcUaGateway(url, sc.model, sc.disturbance_measured,
                                                      i, timeout_s=5.0))
            (end,) = led.rows("SELECT status, detail FROM run_ends")
            assert end["status"] == "failed" and "PlantLinkError" in end["detail"]
            assert len(led.rows("SELECT * FROM horizons")) == 0  # killed in the first horizon
            assert led.verify()[0].ok
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_competition_needs_a_copy_of_the_plant_for_every_run(served: str) -> None:
    """Five copies served; a sixth is named as missing, in one line, before anything runs."""
    OpcUaGateway(served, CASE_STUDY.model, True, 4).close()
    with pytest.raises(PlantLinkError, match=r"serves no copy 5 of the plant 'surge-tank' "
                                             r"\(`plant serve --instances N` serves N copies\)"):
        OpcUaGateway(served, CASE_STUDY.model, True, 5)
