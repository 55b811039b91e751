"""Checks of the protocol: metadata, init, every verb, the bounds, determinism, latency."""

from __future__ import annotations

import numpy as np

from cloudapc.conformance.checks.base import (
    ALONE,
    IDLE_SHARE,
    PAUSE_EVERY,
    PAUSE_S,
    SAME,
    CheckFailed,
    check,
    const,
    fmt,
    limits_held,
    no_verdicts,
    steady,
)
from cloudapc.conformance.harness import Harness
from cloudapc.protocol import PROTOCOL_VERSION, ConstraintsUpdate
from cloudapc.wire import Mode


@check("hard", "the controller's metadata: name, version, price, bandwidth, protocol",
       starts=1)
def check_metadata(h: Harness) -> str:
    s = h.session()
    info = s.info
    problems = []
    if not info.name.strip():
        problems.append("ControllerInfo.name is empty")
    elif h.target.plugin is not None and info.name != h.target.name:
        problems.append(f"ControllerInfo.name is {info.name!r} but the entry point is "
                        f"{h.target.name!r}: use one name for both")
    if not info.version.strip():
        problems.append("ControllerInfo.version is empty")
    if not info.vendor.strip():
        problems.append("ControllerInfo.vendor is empty")
    if len(info.currency) != 3 or not info.currency.isalpha() or not info.currency.isupper():
        problems.append(f"ControllerInfo.currency {info.currency!r} is not an ISO 4217 code "
                        f"such as USD")
    if info.bandwidth <= 0:
        problems.append("ControllerInfo.bandwidth is 0: declare the closed-loop bandwidth you "
                        f"designed for, in rad per {h.spec.time_unit}")
    if info.protocol_version.split(".")[0] != PROTOCOL_VERSION.split(".")[0]:
        problems.append(f"protocol {info.protocol_version}, the platform speaks "
                        f"{PROTOCOL_VERSION}")
    if problems:
        raise CheckFailed("; ".join(problems))
    return (f"{info.name} {info.version} by {info.vendor}: {info.price:g} {info.currency}/h, "
            f"bandwidth {info.bandwidth:g} rad/{h.spec.time_unit}, protocol "
            f"{info.protocol_version}")


@check("hard", "init accepts the plant spec")
def check_init(h: Harness) -> str:
    h.session()  # a SessionError names what init raised
    return f"accepted the {h.spec.plant} spec ({len(h.spec.inputs)} inputs, " \
           f"{len(h.spec.outputs)} outputs)"


@check("hard", "every verb answers with the right shape and finite numbers", starts=1)
def check_verbs(h: Harness) -> str:
    s = h.session(fresh=True)  # in a full run, the one metadata and init started
    plant = h.plant
    x, u = steady(h, plant.model.d_nominal.tolist())
    same = ConstraintsUpdate(u_min=tuple(plant.u_min), u_max=tuple(plant.u_max),
                             du_max=tuple(plant.du_max))
    # observe, handover, step; control taken away (observe) and given back (a second
    # handover), all with shadow moves and a constraints update in between
    observe: list[Mode] = ["observe"] * 5
    steps: list[Mode] = ["step"] * 9
    plan: list[Mode] = [*observe, "handover", *steps, *observe, "handover", *steps]
    tr = h.loop(s, len(plan), x0=x, u0=u, constraints_at={12: same},
                modes=plan.__getitem__)
    no_verdicts(tr, "observe, shadow_step, handover, step and constraints")
    if np.isnan(tr.shadow).any():
        raise CheckFailed("shadow_step gave no move")
    # in control from its first tick and without a shadow, as a competition's run of a
    # controller alone starts; bounds carries this instance on the same way
    s2 = h.session(fresh=True)
    tr2 = h.loop(s2, 10, x0=x, u0=u, observe_first=0, alone=True)
    no_verdicts(tr2, "step right after init")
    return ("observe, shadow_step, handover, step, constraints, a second handover, and step "
            "right after init: 40 ticks, every answer finite")


@check("hard", "MV bounds and rate limits held from adversarial states and set-points")
def check_bounds(h: Harness) -> str:
    plant = h.plant
    m = plant.model
    lo = np.array([s.lo for s in m.outputs])
    hi = np.array([s.hi for s in m.outputs])
    span = hi - lo
    x_lo, x_hi = m.x_nominal.copy(), m.x_nominal.copy()
    x_lo[plant.out] = lo + 0.05 * span
    x_hi[plant.out] = hi - 0.05 * span
    r_lo, r_hi = (lo + 0.02 * span).tolist(), (hi - 0.02 * span).tolist()
    cases = [
        ("low state, high set-points, inputs at their minimum", x_lo, plant.u_min, r_hi),
        ("high state, low set-points, inputs at their maximum", x_hi, plant.u_max, r_lo),
        ("nominal state, inputs at opposite bounds", m.x_nominal,
         np.where(np.arange(m.n_u) % 2 == 0, plant.u_max, plant.u_min),
         m.x_nominal[plant.out].tolist()),
    ]
    s = h.session()  # one instance, handed the plant afresh in each case
    for what, x0, u0, r in cases:
        tr = h.loop(s, 100, x0=x0.tolist(), u0=u0.tolist(), r=const(r), alone=ALONE)
        no_verdicts(tr, what)
        limits_held(h, tr, what)
    return f"{len(cases)} adversarial cases x 100 samples: every move within bounds and rates"


@check("hard", "deterministic: two fresh instances answer the same inputs the same",
       starts=2)
def check_deterministic(h: Harness) -> str:
    plant = h.plant
    x, u = steady(h, plant.model.d_nominal.tolist())
    r = (plant.model.x_nominal[plant.out] * 1.02).tolist()
    a = h.session(fresh=True)
    first = h.loop(a, 60, x0=x, u0=u, r=lambda k: r, observe_first=5)
    no_verdicts(first, "the first instance")
    b = h.session(fresh=True)
    second = h.loop(b, 60, x0=x, u0=u, r=lambda k: r, observe_first=5)
    no_verdicts(second, "the second instance")
    for name, p, q in (("step", first.raw, second.raw), ("shadow_step", first.shadow,
                                                         second.shadow)):
        differ = ~np.isclose(p, q, rtol=SAME, atol=SAME, equal_nan=True)
        if differ.any():
            k = int(np.nonzero(differ.any(axis=1))[0][0])
            raise CheckFailed(f"two fresh instances given the same inputs answered {name} "
                              f"differently at k = {k}: {fmt(p[k])} and {fmt(q[k])}; seed "
                              f"any randomness and do not read clocks or global state")
    return "60 samples, both verbs: identical answers from two fresh instances"


@check("hard", "latency p99 of a tick under the site deadline, and no work between ticks")
def check_latency(h: Harness) -> str:
    """Held in the CPU time the kernel counts to the sandbox, the very budget of a simulated
    competition (docs/sandbox.md), so a loaded machine changes nothing; where no cgroup counts
    it, in the wall clock (marked). The same count between ticks gives away a sandbox that
    computes while it has nothing to answer (a spinner starving the machine): the budget counts
    only its ticks, so the kit holds the rest against ``IDLE_SHARE`` of a core."""
    s = h.session()
    plant = h.plant
    x, u = steady(h, plant.model.d_nominal.tolist())
    r = (plant.model.x_nominal[plant.out] * 1.01).tolist()
    tr = h.loop(s, 400, x0=x, u0=u, r=lambda k: r,
                pauses=lambda i: PAUSE_S if i % PAUSE_EVERY == PAUSE_EVERY // 2 else 0.0)
    no_verdicts(tr, "400 ticks in closed loop")
    counted = len(tr.cpu_s) == len(tr.round_trip_s)
    what = "CPU time" if counted else "round trip (wall clock: no cgroup counts CPU time here)"
    # the first includes warm-up of caches
    times = np.asarray((tr.cpu_s if counted else tr.round_trip_s)[1:]) * 1e3
    med, p99 = float(np.median(times)), float(np.percentile(times, 99))
    limit = h.deadline_s * 1e3
    if p99 > limit:
        raise CheckFailed(f"p99 {what} of a tick {p99:.1f} ms (median {med:.1f} ms) exceeds "
                          f"the site deadline {limit:g} ms: a late answer is a fault that hands "
                          f"the plant to the local PI; do the heavy work in init")
    found = f"{what} of a tick: median {med:.2f} ms, p99 {p99:.2f} ms (deadline {limit:g} ms)"
    if not tr.idle_wall_s:  # in process, or no cgroup counts the sandbox's CPU time
        return found + "; between ticks: not measured"
    idle_cpu, idle_wall = sum(tr.idle_cpu_s), sum(tr.idle_wall_s)
    busy = idle_cpu / idle_wall
    between = (f"{busy:.2f} cores busy between ticks ({1e3 * idle_cpu:.1f} ms of CPU time in "
               f"{1e3 * idle_wall:.0f} ms with no tick to answer)")
    if busy > IDLE_SHARE:
        raise CheckFailed(f"work between ticks: its sandbox kept {between}; allowed "
                          f"{IDLE_SHARE:g} of a core: the budget counts a tick's CPU time, and "
                          f"between ticks the machine belongs to the site and the other "
                          f"vendors; compute in the ticks and leave no thread or process "
                          f"running between them")
    return f"{found}; {between}"
