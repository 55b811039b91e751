"""The runs through real processes (plant server, site, cloud) are held to a competition in one
process on the same scenario: the case study's first two hours (four horizons, every kind of
decision the whole case study makes: handovers between vendors, the oracle's replays), computed
once for both files that use it (one pytest-xdist group with the case study's users:
tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from site_processes import short_case_study

from cloudapc.runtime import Competition, compete
from cloudapc.scenarios import load_scenario

HOURS = 2.0


@pytest.fixture(scope="session")
def two_hours(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Competition]:
    """The scenario file of the case study's first two hours, and its competition here. The
    sandboxes' wall-clock backstop is raised (a dozen processes share two cores in the runs it
    is held to; it changes no figure unless it fires)."""
    path = short_case_study(tmp_path_factory.mktemp("two-hours"), HOURS, backstop_ms=60_000)
    return path, compete(load_scenario(path))
