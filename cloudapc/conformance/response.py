"""Closed-loop step responses on the kit's real plant: the figures of each loop that the kit's
``bandwidth`` check judges and the platform's stability guard switches by (docs/stability.md).

One experiment per output, ``STEP_TIME_H`` of the plant's time (``STEP_SAMPLES`` samples where
the unit is not hours): a fresh instance observes the plant at rest at its nominal outputs (the
real plant's own steady state: under a mismatch its steady input is not the nominal one) for
the first ``OBSERVE_SHARE`` of it, as a vendor in a competition observes the plant before it is
handed it; then it is handed the plant and that output's set-point steps by ``STEP_SHARE`` of
its range, the others held. From the output's trace after the step: the bandwidth ``1 / t63``
and the settling time in the 2 % band.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from cloudapc.conformance.loops import Loop

if TYPE_CHECKING:  # the experiments run on the harness (which imports nothing of this)
    from cloudapc.conformance.harness import Harness, Trace

#: settled: within this share of the initial error (or of the step)
BAND = 0.02
#: the set-point step, as a share of the output's range: small, so the loop stays linear and no
#: limit bites
STEP_SHARE = 0.01
#: the step experiment's length in the plant's time unit when that is hours (1 h: 500 samples
#: of the surge tank), and in samples otherwise
STEP_TIME_H = 1.0
STEP_SAMPLES = 500
#: the share of the experiment the instance observes before the step: a fresh MPC handed a
#: mismatched plant at once spends its first samples learning the mismatch (its disturbance
#: estimate), which would be measured as a slower loop than the one a competition hands over
OBSERVE_SHARE = 0.1
#: the share of the final value that defines the rise time ``t63`` (a first-order loop's time
#: constant)
RISE = 0.632


def settling_times(y: np.ndarray, r: Sequence[float] | np.ndarray, e0: Sequence[float]
                   | np.ndarray, dt: float) -> list[float | None]:
    """Per output of ``y (n+1, n_y)``: the time after which the error to ``r (n_y,)`` stays
    within ``BAND`` of the initial error ``e0 (n_y,)``; None unless it stays there for the last
    tenth of the run at least (NaN is never inside). ``dt`` in the plant's time unit."""
    out: list[float | None] = []
    for j in range(y.shape[1]):
        err = np.abs(r[j] - y[:, j])
        band = max(BAND * abs(e0[j]), 1e-9)
        outside = np.nonzero(~(err <= band))[0]
        if len(outside) == 0:
            out.append(0.0)
        elif outside[-1] >= len(err) - max(len(err) // 10, 1):
            out.append(None)
        else:
            out.append(float((outside[-1] + 1) * dt))
    return out


def rise_bandwidth(e: np.ndarray, dt: float) -> float:
    """``1 / t63`` of a normalised step response ``e (n+1,)`` (0 before, 1 at the target), with
    ``t63`` interpolated between samples: the bandwidth of the first-order loop with that
    rise; 0 if it never reaches 63 %."""
    above = np.nonzero(e >= RISE)[0]
    if len(above) == 0:
        return 0.0
    i = int(above[0])
    frac = (RISE - e[i - 1]) / (e[i] - e[i - 1]) if i > 0 else 0.0
    return float(1.0 / max((i - 1 + frac) * dt, 1e-12))


def step_samples(h: Harness) -> int:
    """The whole experiment, observation included."""
    m = h.plant.model
    return round(STEP_TIME_H / m.dt) if m.time_unit == "h" else STEP_SAMPLES


def observe_samples(h: Harness) -> int:
    """The samples the instance observes before the step."""
    return round(OBSERVE_SHARE * step_samples(h))


def step_time(time_unit: str) -> str:
    """How long the step itself lasts, for messages: ``0.9 h``, or ``450 samples``."""
    if time_unit == "h":
        return f"{STEP_TIME_H * (1 - OBSERVE_SHARE):g} h"
    return f"{round(STEP_SAMPLES * (1 - OBSERVE_SHARE))} samples"


def step_response(h: Harness, j: int) -> tuple[Loop, Trace]:
    """The closed loop on output ``j``: a set-point step of ``STEP_SHARE`` of its range, on a
    fresh instance of ``h``'s target (the figures must not depend on what ran before), after
    it observed the plant at rest; the figures and the trace (whose verdicts the caller judges:
    figures of a trace cut short by a fault are of the part that ran)."""
    plant = h.plant
    m = plant.model
    sig = m.outputs[j]
    r0 = m.x_nominal[plant.out].copy()
    r1 = r0.copy()
    r1[j] += STEP_SHARE * (sig.hi - sig.lo)
    before, after = r0.tolist(), r1.tolist()
    n0 = observe_samples(h)
    x0 = m.x_nominal.tolist()
    u0 = plant.steady_input(x0, m.d_nominal.tolist())  # at rest on the real plant
    tr = h.loop(h.session(fresh=True), step_samples(h), x0=x0, u0=u0, observe_first=n0,
                r=lambda k: after if k >= n0 else before)
    y = tr.y[n0:, [j]]  # from the step on (empty if a fault cut it before)
    e = (y[:, 0] - r0[j]) / (r1[j] - r0[j])
    settle = settling_times(y, [r1[j]], [r1[j] - r0[j]], m.dt)[0] if len(y) else None
    if tr.verdicts:  # cut short: not known to settle
        settle = None
    return Loop(sig.name, settle, rise_bandwidth(e, m.dt)), tr


class StepFault(Exception):
    """The controller faulted during a step experiment; the message names the step and the
    verdict."""


def measure_loops(h: Harness) -> tuple[Loop, ...]:
    """Every output's step response, each on a fresh instance of ``h``'s target; a fault in
    one raises :class:`StepFault`."""
    out = []
    for j in range(h.plant.model.n_y):
        loop, tr = step_response(h, j)
        if tr.verdicts:
            k, verdict, detail = tr.verdicts[0]
            raise StepFault(f"set-point step on {loop.output}: {verdict} at k = {k}: {detail}")
        out.append(loop)
    return tuple(out)
