"""Fixtures shared across the suite: competitions are slow, so each runs once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from cloudapc.runtime import Competition, compete
from cloudapc.scenarios import load_scenario

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def case_study() -> Competition:
    """The seed's case study: the platform and every controller alone."""
    return compete(load_scenario())


@pytest.fixture(scope="session")
def setpoint_changes() -> Competition:
    return compete(load_scenario(DATA / "setpoint_changes.toml"))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA
