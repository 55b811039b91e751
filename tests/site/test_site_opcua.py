"""The plant on OPC UA (issue 15): ``cloudapc-market plant serve`` serves a scenario's simulated
plant in a process of its own on 127.0.0.1, and the platform runs on it through the site's
OPC UA gateway. Stepped, the run is the in-process simulation's to 1e-9 (the case study's first
two hours: ``conftest.py``)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from asyncua import sync, ua

from cloudapc.ledger import Ledger
from cloudapc.report import table2, table3
from cloudapc.runtime import Competition, compete
from cloudapc.scenarios import load_scenario
from cloudapc.site.opcua import PLANT_URI, OpcUaGateway, PlantLinkError, served_map

ROOT = Path(__file__).resolve().parents[2]
CASE_STUDY = load_scenario()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve(*args: str) -> tuple[subprocess.Popen[str], str]:
    """``plant serve ARGS`` on a free port, once it says it serves; its URL."""
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "cloudapc.cli", "plant", "serve",
                             "--port", str(port), *args], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None
    line = proc.stdout.readline()  # its first line, once listening
    if "serving" not in line:
        proc.kill()
        raise AssertionError(f"plant serve did not start: {line!r} {proc.stderr.read()!r}")
    return proc, f"opc.tcp://127.0.0.1:{port}/cloudapc"


@pytest.fixture(scope="module")
def served(two_hours: tuple[Path, Competition]) -> Iterator[str]:
    """The plant of the case study's first two hours, stepped, a copy for the platform and one
    for each of the four controllers alone."""
    proc, url = _serve("--stepped", "--instances", "5", "--scenario", str(two_hours[0]))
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


def test_the_plant_publishes_units_ranges_and_refuses_a_stale_step(served: str) -> None:
    model = CASE_STUDY.model
    with sync.Client(served) as client:
        ns = client.get_namespace_index(PLANT_URI)
        nodes = served_map(model, ns, measured=True)
        level = client.get_node(nodes.outputs["v"])
        eu = level.get_child("0:EngineeringUnits").read_value()  # the standard's names
        rng = level.get_child("0:EURange").read_value()
        sig = model.outputs[0]
        assert eu.DisplayName.Text == sig.unit and (rng.Low, rng.High) == (sig.lo, sig.hi)
        assert client.get_node(nodes.sample).read_value() >= 0
        with pytest.raises(ua.UaStatusCodeError):  # an output is the plant's, not the site's
            level.write_value(ua.DataValue(ua.Variant(1.0, ua.VariantType.Double)))
        here = client.get_node(nodes.sample).read_value()
        plant = client.get_node(nodes.plant)
        for k in {max(here - 1, 0), here + 1} - {here}:  # a stale and a future sample
            with pytest.raises(ua.UaStatusCodeError, match="BadInvalidArgument"):
                plant.call_method(client.get_node(nodes.step), k)
        assert client.get_node(nodes.sample).read_value() == here
        with pytest.raises(ua.UaStatusCodeError):  # nor its counter, nor its truth
            client.get_node(nodes.sample).write_value(ua.DataValue(ua.Variant(
                0, ua.VariantType.Int64)))


def test_in_real_time_the_plant_waits_for_its_site_then_moves_on_by_itself() -> None:
    """A plant in real time stands at sample 0 until a command is written, then moves every
    period whatever the site does, counting each sample no command was written in; ``compete
    --plant`` will not drive it (the site process does)."""
    proc, url = _serve("--speed", "360")  # 7.2 s / 360 = 20 ms a sample, 60 s in all
    try:
        with sync.Client(url) as client:
            nodes = served_map(CASE_STUDY.model, client.get_namespace_index(PLANT_URI), True)
            sample, late = client.get_node(nodes.sample), client.get_node(nodes.late)
            assert client.get_node(nodes.period).read_value() == pytest.approx(0.02)
            time.sleep(0.3)
            assert sample.read_value() == 0  # waiting for its site
            client.get_node(nodes.inputs["q_i"]).write_value(ua.DataValue(ua.Variant(
                600.0, ua.VariantType.Double)))
            time.sleep(0.5)
            missed = late.read_value()  # first: the plant may move on between the two reads
            moved = sample.read_value()
            assert moved >= 10
            assert moved - 2 <= missed <= moved  # one command, in sample 0: the rest late
        with pytest.raises(PlantLinkError, match="runs in 'realtime' time: `compete --plant` "
                                                 "needs `plant serve --stepped`"):
            OpcUaGateway(url, CASE_STUDY.model, True)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_a_plant_that_is_not_there_is_one_line() -> None:
    url = f"opc.tcp://127.0.0.1:{_free_port()}/cloudapc"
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


def test_serving_beyond_loopback_needs_the_development_flag() -> None:
    proc = subprocess.run([sys.executable, "-m", "cloudapc.cli", "plant", "serve", "--host",
                           "0.0.0.0"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "without security" in proc.stderr and "--allow-insecure-network" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_plant_that_goes_away_ends_the_run_in_one_line_and_the_ledger_says_so(
        tmp_path: Path) -> None:
    short = ROOT / "tests" / "data" / "short.toml"
    proc, url = _serve("--stepped", "--scenario", str(short))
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
