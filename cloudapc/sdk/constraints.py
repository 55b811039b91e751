"""Helpers for MV bounds and rate limits."""

from __future__ import annotations

import numpy as np


def move_limits(
    u_prev: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The box a move may take from ``u_prev``: bounds and rate limits together.

    Where ``u_prev`` lies outside the bounds (after the platform tightened them) the rate limit
    wins, so the move heads for the bounds as fast as it may.
    """
    lo = np.maximum(u_min, u_prev - du_max)
    hi = np.minimum(u_max, u_prev + du_max)
    lo = np.minimum(lo, u_prev + du_max)
    hi = np.maximum(hi, u_prev - du_max)
    return lo, hi


def clamp_move(
    u: np.ndarray, u_prev: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray
) -> tuple[np.ndarray, bool]:
    """``u`` clipped into :func:`move_limits`; the flag tells whether anything was clipped."""
    lo, hi = move_limits(u_prev, u_min, u_max, du_max)
    out = np.minimum(np.maximum(u, lo), hi)
    return out, bool(np.any(out != u))


def cap_while_at_lower(
    u: np.ndarray, u_min: np.ndarray, capped: int, at_lower: int, cap: float,
    error: float | None = None,
) -> tuple[np.ndarray, bool]:
    """Cap input ``capped`` at ``cap`` while input ``at_lower`` sits at its lower bound and the
    protected output's ``error`` (set-point minus measurement) is not positive.

    The seed's rule for the surge tank (section 4.5): once the water flow is shut off, the feed
    flow is held at the outflow so the level stays put. Applied only while the water is already
    at its bound: at any other time, with integration frozen, it would hold inflow equal to
    outflow and the level could never return to its set-point. And released while the level is
    below its set-point: with any gain error on the feed, the nominal outflow no longer balances
    the tank, and a cap held there would drain it.
    """
    if error is not None and error > 0:
        return u, False
    if u[at_lower] <= u_min[at_lower] and u[capped] > cap:
        out = u.copy()
        out[capped] = cap
        return out, True
    return u, False
