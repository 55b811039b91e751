"""Each controller alone on ``tests/data/short.toml`` against its stored trajectory.

A failure means the closed-loop behaviour changed. If that was the intent, regenerate with
``python tests/data/make_golden.py`` and say why in the commit.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parents[1] / "data"
_spec = importlib.util.spec_from_file_location("make_golden", DATA / "make_golden.py")
assert _spec is not None and _spec.loader is not None
make_golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_golden)


@pytest.fixture(scope="module")
def fresh() -> dict[str, np.ndarray]:
    return make_golden.trajectories()


@pytest.mark.parametrize("name", make_golden.CONTROLLERS)
def test_trajectory_matches_golden(name: str, fresh: dict[str, np.ndarray]) -> None:
    golden = np.load(DATA / "golden_short.npz")
    # outputs to 1e-6 of their units; inputs to 1e-3 m3/h (the QP solver's tolerance, scaled by the
    # rate limit, is about 1e-4 m3/h)
    np.testing.assert_allclose(fresh[f"{name}_y"], golden[f"{name}_y"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(fresh[f"{name}_u"], golden[f"{name}_u"], rtol=0, atol=1e-3)
