"""The site's safety layer: clamps to MV bounds and rate limits, rejects unusable moves."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloudapc.site import SafetyLayer


@pytest.fixture
def layer() -> SafetyLayer:
    return SafetyLayer(u_min=[300.0, 0.0], u_max=[1200.0, 750.0], du_max=[100.0, 100.0])


@pytest.mark.parametrize(("u", "u_prev", "want"), [
    ([900.0, 150.0], [600.0, 150.0], [700.0, 150.0]),      # rate up
    ([600.0, 0.0], [600.0, 150.0], [600.0, 50.0]),         # rate down
    ([1250.0, 150.0], [1180.0, 150.0], [1200.0, 150.0]),   # upper bound
    ([600.0, -30.0], [600.0, 20.0], [600.0, 0.0]),         # lower bound
    ([1500.0, -200.0], [1150.0, 60.0], [1200.0, 0.0]),     # both at once
    ([1400.0, 150.0], [1400.0, 150.0], [1300.0, 150.0]),   # outside: made to head back
])
def test_clamp_limits_the_move(layer, u, u_prev, want):
    out, clamped = layer.clamp(u, u_prev)
    np.testing.assert_allclose(out, want)
    assert clamped


@pytest.mark.parametrize(("u", "u_prev"), [
    ([700.0, 50.0], [600.0, 150.0]),       # exactly at both rate limits
    ([1200.0, 0.0], [1150.0, 50.0]),       # exactly at both bounds
    ([650.0, 180.0], [600.0, 150.0]),      # inside
    ([700.0 + 1e-8, 50.0], [600.0, 150.0]),  # within the rounding tolerance
    ([1300.0, 150.0], [1400.0, 150.0]),    # outside the bounds: back at the rate limit
])
def test_moves_at_the_limit_are_not_clamps(layer, u, u_prev):
    out, clamped = layer.clamp(u, u_prev)
    assert not clamped
    np.testing.assert_allclose(out, u, rtol=0, atol=1e-7)


def test_clamped_output_is_within_the_limits(layer):
    rng = np.random.default_rng(0)
    for _ in range(200):
        u_prev = [rng.uniform(300, 1200), rng.uniform(0, 750)]
        u = [rng.uniform(0, 1500), rng.uniform(-200, 1000)]
        out, clamped = layer.clamp(u, u_prev)
        for v, p, lo, hi in zip(out, u_prev, layer.u_min, layer.u_max, strict=True):
            assert lo <= v <= hi and abs(v - p) <= 100.0 + 1e-9
        assert clamped == (not np.allclose(out, u))


@pytest.mark.parametrize("u", [None, [600.0], [600.0, 150.0, 1.0], [math.nan, 150.0],
                               [600.0, math.inf], [600.0, -math.inf], [600.0, None],
                               [600.0, "150"]])
def test_valid_rejects_unusable_moves(layer, u):
    reason = layer.valid(u)
    assert isinstance(reason, str) and reason


@pytest.mark.parametrize("u", [[600.0, 150.0], [600, 150], (1200.0, 0.0),
                               [np.float64(600.0), np.float64(150.0)]])
def test_valid_accepts_usable_moves(layer, u):
    assert layer.valid(u) is None
