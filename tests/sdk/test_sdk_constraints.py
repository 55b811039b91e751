"""MV bounds and rate limits: move_limits, clamp_move, cap_while_at_lower."""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.sdk import cap_while_at_lower, clamp_move, move_limits

U_MIN = np.array([300.0, 0.0])
U_MAX = np.array([1200.0, 750.0])
DU = np.array([100.0, 100.0])


def test_move_limits_inside_the_bounds_is_the_rate_box():
    lo, hi = move_limits(np.array([600.0, 150.0]), U_MIN, U_MAX, DU)
    np.testing.assert_array_equal(lo, [500.0, 50.0])
    np.testing.assert_array_equal(hi, [700.0, 250.0])


def test_move_limits_near_the_bounds_is_cut_by_them():
    lo, hi = move_limits(np.array([1150.0, 30.0]), U_MIN, U_MAX, DU)
    np.testing.assert_array_equal(lo, [1050.0, 0.0])
    np.testing.assert_array_equal(hi, [1200.0, 130.0])


def test_move_limits_outside_the_bounds_head_back_at_the_rate_limit():
    # far above q_i's max and far below q_w's min: one rate limit towards the bounds
    lo, hi = move_limits(np.array([1500.0, -250.0]), U_MIN, U_MAX, DU)
    np.testing.assert_array_equal(lo, [1400.0, -150.0])
    np.testing.assert_array_equal(hi, [1400.0, -150.0])
    # just outside: anywhere from the bound to one rate limit further in
    lo, hi = move_limits(np.array([1250.0, -50.0]), U_MIN, U_MAX, DU)
    np.testing.assert_array_equal(lo, [1150.0, 0.0])
    np.testing.assert_array_equal(hi, [1200.0, 50.0])
    # one rate limit or more outside: exactly one rate limit towards the bounds
    lo, hi = move_limits(np.array([1300.0, -100.0]), U_MIN, U_MAX, DU)
    np.testing.assert_array_equal(lo, [1200.0, 0.0])
    np.testing.assert_array_equal(hi, [1200.0, 0.0])


@pytest.mark.parametrize(("u", "u_prev", "want", "flag"), [
    ([650.0, 200.0], [600.0, 150.0], [650.0, 200.0], False),   # inside
    ([700.0, 50.0], [600.0, 150.0], [700.0, 50.0], False),     # exactly at the rate limits
    ([900.0, 150.0], [600.0, 150.0], [700.0, 150.0], True),    # rate up
    ([600.0, -20.0], [600.0, 150.0], [600.0, 50.0], True),     # rate down
    ([1300.0, 150.0], [1150.0, 150.0], [1200.0, 150.0], True), # upper bound
    ([600.0, -10.0], [600.0, 20.0], [600.0, 0.0], True),       # lower bound
    ([1250.0, -50.0], [1300.0, -80.0], [1200.0, 0.0], True),   # outside: back to the bounds
    ([1100.0, 10.0], [1250.0, -50.0], [1150.0, 10.0], True),   # outside: rate limit downwards
    ([1300.0, 40.0], [1300.0, 40.0], [1200.0, 40.0], True),    # staying outside is clipped
])
def test_clamp_move(u, u_prev, want, flag):
    out, clipped = clamp_move(np.array(u), np.array(u_prev), U_MIN, U_MAX, DU)
    np.testing.assert_array_equal(out, want)
    assert clipped is flag


def test_cap_applies_while_the_water_is_at_its_lower_bound():
    u = np.array([800.0, 0.0])
    out, capped = cap_while_at_lower(u, U_MIN, capped=0, at_lower=1, cap=750.0)
    np.testing.assert_array_equal(out, [750.0, 0.0])
    assert capped
    np.testing.assert_array_equal(u, [800.0, 0.0])  # the input is not modified in place


@pytest.mark.parametrize("u", [[800.0, 0.5], [800.0, 150.0], [750.0, 0.0], [700.0, 0.0]])
def test_cap_does_not_apply_otherwise(u):
    arr = np.array(u)
    out, capped = cap_while_at_lower(arr, U_MIN, capped=0, at_lower=1, cap=750.0)
    np.testing.assert_array_equal(out, u)
    assert not capped
