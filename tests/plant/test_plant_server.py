"""The plant server on its own (``cloudapc/plant/server.py``, ``cloudapc-market plant serve``):
what it publishes on OPC UA and refuses, its clock in real time, and its network policy. The
runs through it are ``tests/site/test_site_opcua.py``'s."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from asyncua import sync, ua
from site_processes import ROOT, plant

from cloudapc.scenarios import load_scenario
from cloudapc.site.opcua import PLANT_URI, OpcUaGateway, PlantLinkError, served_map

CASE_STUDY = load_scenario()


@pytest.fixture(scope="module")
def served() -> Iterator[str]:
    """The case study's plant, stepped."""
    proc, url = plant("--stepped")
    yield url
    proc.terminate()
    proc.wait(timeout=30)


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
        plant = client.get_node(nodes.plant)
        plant.call_method(client.get_node(nodes.step), 0)  # one step: sample 0 is past
        here = client.get_node(nodes.sample).read_value()
        assert here == 1
        for k in (here - 1, here + 1):  # a stale and a future sample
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
    proc, url = plant("--speed", "360")  # 7.2 s / 360 = 20 ms a sample, 60 s in all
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


def test_serving_beyond_loopback_needs_the_development_flag() -> None:
    proc = subprocess.run([sys.executable, "-m", "cloudapc.cli", "plant", "serve", "--host",
                           "0.0.0.0"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "without security" in proc.stderr and "--allow-insecure-network" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
