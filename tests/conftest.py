"""Fixtures shared across the suite: competitions are slow, so each runs once per session."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from cloudapc.runtime import Competition, compete
from cloudapc.scenarios import load_scenario

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session", autouse=True)
def default_ledger(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Commands run without ``--ledger`` write here, never into the user's own ledger."""
    path = tmp_path_factory.mktemp("ledger") / "default-ledger.db"
    before = os.environ.get("CLOUDAPC_LEDGER")
    os.environ["CLOUDAPC_LEDGER"] = str(path)
    yield path
    if before is None:
        os.environ.pop("CLOUDAPC_LEDGER", None)
    else:
        os.environ["CLOUDAPC_LEDGER"] = before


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
