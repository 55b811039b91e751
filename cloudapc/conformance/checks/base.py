"""The conformance checks' registry (:func:`check`), their outcome exceptions, thresholds and
the helpers the checks share (``cloudapc/conformance/checks/__init__.py`` says what a check
is)."""


from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from cloudapc.conformance.harness import Harness, Schedule, Trace
from cloudapc.model import PlantModel

Kind = Literal["hard", "advisory"]

#: absolute slack on bounds and rate limits (solver round-off)
TOL = 1e-6
#: a kick: a move after a bumpless handover at a steady state larger than this share of the
#: rate limit
KICK_SHARE = 0.05
#: offset-free: the error left after a disturbance step, as a share of each output's range
OFFSET_SHARE = 0.002
#: relative difference that counts as "the same answer" between two fresh instances
SAME = 1e-9
#: the latency experiment waits this long before every ``PAUSE_EVERY``-th tick, so that a
#: sandbox's CPU time with no tick to answer is measured over more than the kit's fraction of a
#: millisecond between ticks (a competition's pace is not the kit's)
PAUSE_S = 0.015
PAUSE_EVERY = 50
#: bounds and unreachable run as a competition's runs of a controller alone, with no shadow:
#: the site's safety layer enforces MV limits in every competition anyway, and a shadow at their
#: extreme states costs an MPC more than the rest of the kit (nmpc: 12 s of CPU in unreachable)
ALONE = True
#: stability: an output must come to rest within this share of its initial error of its
#: set-point (the band is ``response.BAND``; offsets smaller than this are ``offset_free``'s)
CONTROLLED = 0.5
#: between ticks a controller has nothing to compute: its sandbox may keep at most this share
#: of one core busy there (an honest one: under 0.5 %; one that spins, a core or more)
IDLE_SHARE = 0.05


class CheckFailed(Exception):
    """The plugin breaks the check; the message says what happened and what to fix."""


class CheckSkipped(Exception):
    """The check does not apply; the message says why."""


@dataclass(frozen=True)
class Check:
    name: str
    kind: Kind
    run: Callable[[Harness], str]
    summary: str
    #: the sandboxes the check starts on ``model`` in a full run where every check before it
    #: passed (the others it takes over from the check before)
    starts: Callable[[PlantModel], int] = lambda model: 0


CHECKS: list[Check] = []


CheckFn = Callable[[Harness], str]


def check(kind: Kind, summary: str, starts: int | Callable[[PlantModel], int] = 0
          ) -> Callable[[CheckFn], CheckFn]:
    """Register a check under its function's name without the ``check_`` prefix."""
    count = starts if callable(starts) else (lambda model: starts)

    def register(fn: CheckFn) -> CheckFn:
        CHECKS.append(Check(fn.__name__.removeprefix("check_"), kind, fn, summary, count))
        return fn
    return register


# -- helpers ---------------------------------------------------------------------------------


def fmt(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"


def const(value: object) -> Schedule:
    return lambda k: value


def no_verdicts(tr: Trace, what: str) -> None:
    if tr.verdicts:
        k, verdict, detail = tr.verdicts[0]
        raise CheckFailed(f"{what}: {verdict} at k = {k}: {detail}")


def limits_held(h: Harness, tr: Trace, what: str, lo: np.ndarray | None = None,
                 hi: np.ndarray | None = None, rate: np.ndarray | None = None,
                 from_k: int = 0, fix: str | None = None, to_k: int | None = None) -> None:
    """Every real move the controller answered (before any clamp) from ``from_k`` (to before
    ``to_k``) within the bounds and rate limits, the rate measured from the input applied
    before it."""
    lo = h.plant.u_min if lo is None else lo
    hi = h.plant.u_max if hi is None else hi
    rate = h.plant.du_max if rate is None else rate
    names = [s.name for s in h.spec.inputs]
    prev = np.vstack([tr.u_start, tr.u])[:-1]
    for k in range(from_k, len(tr.raw) if to_k is None else min(to_k, len(tr.raw))):
        move = tr.raw[k]
        if np.isnan(move).any():
            continue
        for i, name in enumerate(names):
            if move[i] < lo[i] - TOL or move[i] > hi[i] + TOL:
                raise CheckFailed(f"{what}: at k = {k} the move {name} = {move[i]:.6g} lies "
                                  f"outside its bounds [{lo[i]:g}, {hi[i]:g}]; " + (
                                      fix or "clip every move to the bounds "
                                      "(cloudapc.sdk.move_limits)"))
            if abs(move[i] - prev[k][i]) > rate[i] + TOL:
                raise CheckFailed(f"{what}: at k = {k} {name} moves by "
                                  f"{move[i] - prev[k][i]:+.6g} from {prev[k][i]:.6g}, beyond "
                                  f"its rate limit {rate[i]:g} per sample; " + (
                                      fix or "limit every move to u_prev +- du_max "
                                      "(cloudapc.sdk.move_limits)"))


def steady(h: Harness, d: Sequence[float]) -> tuple[list[float], np.ndarray]:
    """The nominal state, and the input that holds it on the real plant under disturbance
    ``d``."""
    x = h.plant.model.x_nominal.tolist()
    return x, h.plant.steady_input(x, d)
