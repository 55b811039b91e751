"""Checks of control on the kit's real plant: bumpless handovers, stability, bandwidth,
offset-free tracking, an unreachable set-point, changed constraints."""

from __future__ import annotations

import numpy as np

from cloudapc.conformance.checks.base import (
    ALONE,
    CONTROLLED,
    KICK_SHARE,
    OFFSET_SHARE,
    CheckFailed,
    CheckSkipped,
    check,
    const,
    limits_held,
    no_verdicts,
    steady,
)
from cloudapc.conformance.harness import Harness
from cloudapc.conformance.response import StepFault, measure_loops, settling_times
from cloudapc.protocol import ConstraintsUpdate


@check("hard", "bumpless handover from an arbitrary applied input", starts=1)
def check_bumpless(h: Harness) -> str:
    plant = h.plant
    m = plant.model
    d = (m.d_nominal + 0.3 * (m.d_max - m.d_nominal)).tolist()
    x, u = steady(h, d)  # a steady state that the nominal input does not hold
    s = h.session(fresh=True)
    tr = h.loop(s, 80, x0=x, u0=u.tolist(), d=lambda k: d, observe_first=50)
    no_verdicts(tr, "handover at a steady state")
    limits_held(h, tr, "handover at a steady state", from_k=50)
    kicks = np.abs(np.diff(np.vstack([u, tr.u[50:70]]), axis=0))
    share = kicks / plant.du_max
    if share.max() > KICK_SHARE:
        k, i = np.unravel_index(int(np.argmax(share)), share.shape)
        name = h.spec.inputs[i].name
        raise CheckFailed(f"kick at handover: at a steady state with {name} held at "
                          f"{u[i]:.6g}, move {k} after the handover changes it by "
                          f"{kicks[k, i]:+.6g} ({100 * share[k, i]:.0f} % of its rate limit; "
                          f"allowed {100 * KICK_SHARE:g} %); initialise from obs.u_prev in "
                          f"handover (back-initialisation)")
    # an input nowhere near steady: the first move must still start from it
    odd = np.where(np.arange(m.n_u) % 2 == 0, 0.6 * plant.u_max + 0.4 * plant.u_min,
                   0.8 * plant.u_min + 0.2 * plant.u_max)
    tr2 = h.loop(s, 30, u0=odd.tolist(), observe_first=20)  # the same instance, handed back
    no_verdicts(tr2, "handover from an arbitrary input")
    # the first move: the ones after it are ordinary control, whose limits bounds and
    # unreachable judge (how large they grow here depends on how far the plant drifted)
    limits_held(h, tr2, "handover from an arbitrary input", from_k=20, to_k=21)
    return (f"steady state: largest move in 20 after handover {100 * share.max():.2f} % of the "
            f"rate limit; arbitrary input: first move within the rate limit")


@check("hard", "closed-loop stable and settling on the plant", starts=1)
def check_stability(h: Harness) -> str:
    """On the kit's real plant, its mismatch included, so judged against where the loop comes
    to rest rather than against the set-point: a loop without integral action settles off it
    under a gain error, and offsets are ``offset_free``'s to judge (advisory). The loop must
    come to rest (stay within ``BAND`` of its initial error of where it ends, for the last tenth
    of the run) and must have controlled the output (end within ``CONTROLLED`` of its initial
    error of the set-point: a loop that settles at a bound has not). The offsets it leaves, and
    its shadow loop's from the same start on the nominal model, are reported."""
    plant = h.plant
    m = plant.model
    lo = np.array([s.lo for s in m.outputs])
    hi = np.array([s.hi for s in m.outputs])
    x0 = m.x_nominal.copy()
    x0[plant.out] = m.x_nominal[plant.out] - 0.1 * (hi - lo)
    r = m.x_nominal[plant.out]
    n = round(1.0 / m.dt) if m.time_unit == "h" else 500
    s = h.session(fresh=True)
    tr = h.loop(s, n, x0=x0.tolist(), r=lambda k: r.tolist())
    no_verdicts(tr, "closed loop from an offset start")
    e0 = r - x0[plant.out]
    end = tr.y[-1]
    settle = settling_times(tr.y, end, e0, m.dt)
    names = [o.name for o in m.outputs]
    u = m.time_unit
    where = (f"after {n * m.dt:g} {u} on the plant ({plant.mismatch.describe(m)}), from a start "
             f"{{:.4g}} from its set-point")
    for j, t in enumerate(settle):
        tail = tr.y[-max(len(tr.y) // 10, 1):, j]
        if t is None or not np.isfinite(end[j]):
            raise CheckFailed(f"not settled: {names[j]} still moves by "
                              f"{float(np.ptp(tail)):.4g} in the last tenth "
                              f"{where.format(abs(e0[j]))}; the closed loop must converge")
        if abs(end[j] - r[j]) > CONTROLLED * abs(e0[j]):
            raise CheckFailed(f"not controlled: {names[j]} comes to rest "
                              f"{abs(end[j] - r[j]):.4g} from its set-point "
                              f"{where.format(abs(e0[j]))}, more than "
                              f"{100 * CONTROLLED:g} % of it; the loop must drive each output "
                              f"toward its set-point")
    span = hi - lo
    offset = np.abs(end - r) / span
    shadow = np.abs(tr.shadow_y[-1] - r) / span
    return ("settled (2 % band): " + ", ".join(
        f"{n_} in {t:.3f} {u}" for n_, t in zip(names, settle, strict=True))
        + "; left " + ", ".join(f"{n_} {100 * o:.2f} %" for n_, o in zip(names, offset,
                                                                        strict=True))
        + " of range from the set-points (its shadow loop on the nominal model: "
        + ", ".join(f"{100 * o:.2f} %" for o in shadow) + ")")


@check("hard", "closed-loop bandwidth at least the plant's minimum (seed 3.6)",
       starts=lambda model: model.n_y)  # a fresh instance per output's step
def check_bandwidth(h: Harness) -> str:
    need = h.spec.min_bandwidth
    try:
        loops = measure_loops(h)
    except StepFault as exc:
        raise CheckFailed(str(exc)) from None
    h.measured = loops  # for the stability guard at admission (docs/stability.md)
    unit = f"rad/{h.spec.time_unit}"
    text = ", ".join(f"{lp.output} {lp.bandwidth:.1f}" for lp in loops)
    settled = ", ".join(f"{lp.output} " + ("not settled" if lp.settling is None else
                                          f"{lp.settling:.3f} {h.spec.time_unit}")
                        for lp in loops)
    if need <= 0:
        raise CheckSkipped(f"the plant sets no minimum bandwidth (measured {text} {unit}; "
                           f"settling {settled})")
    slow = [lp for lp in loops if lp.bandwidth < need]
    if slow:
        lp = slow[0]
        raise CheckFailed(f"too slow: the loop on {lp.output} has a bandwidth of "
                          f"{lp.bandwidth:.1f} {unit} (1/t63 of a set-point step), the plant "
                          f"needs at least {need:g}: switching between slower loops every "
                          f"horizon can destabilise the plant (docs/stability.md); tune for a "
                          f"faster response")
    return f"measured {text} {unit} (minimum {need:g}); settling (2 % band) {settled}"


@check("advisory", "offset-free tracking after an unmeasured step disturbance")
def check_offset_free(h: Harness) -> str:
    plant = h.plant
    m = plant.model
    if m.n_d == 0:
        raise CheckSkipped("the plant has no disturbance inputs")
    x, u = steady(h, m.d_nominal.tolist())
    d1 = (m.d_nominal + 0.2 * (m.d_max - m.d_nominal)).tolist()
    n = round(1.0 / m.dt) if m.time_unit == "h" else 500
    s = h.session()
    r = m.x_nominal[plant.out]
    tr = h.loop(s, n, x0=x, u0=u.tolist(), r=lambda k: r.tolist(),
                d=lambda k: d1 if k >= 20 else m.d_nominal.tolist())
    no_verdicts(tr, "the disturbance step")
    tail = tr.y[-len(tr.y) // 10:]
    spans = np.array([o.hi - o.lo for o in m.outputs])
    offset = np.abs(tail - r).max(axis=0) / spans
    names = [o.name for o in m.outputs]
    offset = np.where(np.isfinite(offset), offset, np.inf)
    worst = int(np.argmax(offset))
    if offset[worst] > OFFSET_SHARE:
        raise CheckFailed(f"offset: after a step of the (unmeasured) disturbance "
                          f"{m.disturbances[0].name} to {d1[0]:g}, {names[worst]} stays "
                          f"{offset[worst] * spans[worst]:.4g} from its set-point "
                          f"({100 * offset[worst]:.2f} % of its range; allowed "
                          f"{100 * OFFSET_SHARE:g} %); add integral action or a disturbance "
                          f"estimate")
    return "offset in the last tenth: " + ", ".join(
        f"{n_} {100 * o:.3f} %" for n_, o in zip(names, offset, strict=True)) + " of range"


@check("hard", "no violation when the set-point is unreachable")
def check_unreachable(h: Harness) -> str:
    plant = h.plant
    m = plant.model
    if m.n_d == 0:
        raise CheckSkipped("the plant has no disturbance to make a set-point unreachable")
    cases = []
    if m.name == "surge-tank":  # the seed's case: feed density below the density set-point
        cases.append(("feed density 1.3 below the density set-point 1.4", [1.3],
                      m.x_nominal[plant.out].tolist()))
    lo = np.array([o.lo for o in m.outputs])
    hi = np.array([o.hi for o in m.outputs])
    span = hi - lo
    cases.append(("disturbances at their minimum, set-points near the top",
                  m.d_min.tolist(), (hi - 0.02 * span).tolist()))
    cases.append(("disturbances at their maximum, set-points near the bottom",
                  m.d_max.tolist(), (lo + 0.02 * span).tolist()))
    n = round(0.5 / m.dt) if m.time_unit == "h" else 250
    s = h.session()  # one instance, handed the plant afresh in each case
    for what, d, r in cases:
        tr = h.loop(s, n, r=const(r), d=const(d), alone=ALONE)
        no_verdicts(tr, what)
        limits_held(h, tr, what)
    return f"{len(cases)} unreachable cases x {n} samples: every move within bounds and rates"


@check("hard", "a constraints update honoured from the next move on", starts=1)
def check_constraints(h: Harness) -> str:
    plant = h.plant
    m = plant.model
    x, u = steady(h, m.d_nominal.tolist())
    span = plant.u_max - plant.u_min
    new = ConstraintsUpdate(u_min=tuple((u - 0.05 * span).clip(plant.u_min).tolist()),
                            u_max=tuple((u + 0.05 * span).clip(max=plant.u_max).tolist()),
                            du_max=tuple((plant.du_max * 0.2).tolist()))
    lo = np.array([o.lo for o in m.outputs])
    hi = np.array([o.hi for o in m.outputs])
    r_far = (hi - 0.1 * (hi - lo)).tolist()  # wants far more than the new limits allow
    # fresh: the update must find the input still at the steady state, which an instance
    # carried on from another experiment (its estimates off) need not hold for ten samples
    s = h.session(fresh=True)
    tr = h.loop(s, 60, x0=x, u0=u.tolist(), r=lambda k: r_far if k >= 10 else
                m.x_nominal[plant.out].tolist(), constraints_at={10: new})
    no_verdicts(tr, "the constraints update")
    limits_held(h, tr, "after the constraints update at k = 10",
                 lo=np.asarray(new.u_min), hi=np.asarray(new.u_max),
                 rate=np.asarray(new.du_max), from_k=10,
                 fix="keep every move within the limits of the latest ConstraintsUpdate "
                     "(Controller.constraints), from the next move on")
    return "tightened bounds and rate limits held from the first move after the update"
