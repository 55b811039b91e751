"""Shared fixtures: the case study's spec as the site has it, and its scaling for vendors."""

from __future__ import annotations

from pathlib import Path

import pytest

from cloudapc.market.scaling import VendorScaling
from cloudapc.protocol import PlantSpec
from cloudapc.runtime import scenario_spec
from cloudapc.scenarios import Scenario, load_scenario

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def physical() -> PlantSpec:
    return scenario_spec(load_scenario())


@pytest.fixture(scope="session")
def scaling(physical: PlantSpec) -> VendorScaling:
    return VendorScaling.of(physical)


@pytest.fixture(scope="session")
def short() -> Scenario:
    """1.5 h with a set-point change and a constraints update (``data/scaled_short.toml``)."""
    return load_scenario(DATA / "scaled_short.toml")
