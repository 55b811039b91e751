"""The ledger tests' shared fixture: a fresh copy of the module's ``recorded`` ledger."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture
def ledger(recorded: Path, tmp_path: Path) -> Path:
    """A copy of the module's ``recorded`` ledger (one real run), for a test to change."""
    path = tmp_path / "ledger.db"
    shutil.copyfile(recorded, path)
    return path
