"""The conformance checks: small named functions, each an experiment through the production
sandbox and wire protocol on the kit run's real plant, the nominal model with a drawn input-gain
mismatch, every tick with the plugin's shadow observation beside the real one
(``harness.Harness``): what a plugin sees of a competition.

A check returns a line of what it measured when it passes, raises :class:`CheckFailed` with what
to fix when it does not, and :class:`CheckSkipped` with why when it does not apply. ``HARD``
checks are protocol or safety breaches (the platform refuses a vendor that fails one);
``ADVISORY`` ones are about control quality. docs/conformance.md lists every check and its
thresholds.

A check asks the harness for a ``fresh`` instance where what it proves needs one (it has seen
nothing but ``init``), and otherwise takes any healthy instance, which may carry on from the
previous passed check. ``starts`` says how many sandboxes a check starts in a full run where the
checks before it passed, so that the kit can start them ahead, in the background.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from cloudapc.conformance.harness import Harness, Schedule, Trace
from cloudapc.conformance.response import StepFault, measure_loops, settling_times
from cloudapc.model import PlantModel
from cloudapc.protocol import PROTOCOL_VERSION, ConstraintsUpdate
from cloudapc.wire import Mode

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


def _fmt(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"


def _const(value: object) -> Schedule:
    return lambda k: value


def _no_verdicts(tr: Trace, what: str) -> None:
    if tr.verdicts:
        k, verdict, detail = tr.verdicts[0]
        raise CheckFailed(f"{what}: {verdict} at k = {k}: {detail}")


def _limits_held(h: Harness, tr: Trace, what: str, lo: np.ndarray | None = None,
                 hi: np.ndarray | None = None, rate: np.ndarray | None = None,
                 from_k: int = 0, fix: str | None = None, to_k: int | None = None) -> None:
    """Every real move the controller answered (before any clamp) from ``from_k`` (to before
    ``to_k``) within the bounds and rate limits, the rate measured from the input applied
    before it."""
    lo = h.u_min if lo is None else lo
    hi = h.u_max if hi is None else hi
    rate = h.du_max if rate is None else rate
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


def _steady(h: Harness, d: Sequence[float]) -> tuple[list[float], np.ndarray]:
    """The nominal state, and the input that holds it on the real plant under disturbance
    ``d``."""
    x = h.model.x_nominal.tolist()
    return x, h.steady_input(x, d)


# -- the checks ------------------------------------------------------------------------------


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
    x, u = _steady(h, h.model.d_nominal.tolist())
    same = ConstraintsUpdate(u_min=tuple(h.u_min), u_max=tuple(h.u_max),
                             du_max=tuple(h.du_max))
    # observe, handover, step; control taken away (observe) and given back (a second
    # handover), all with shadow moves and a constraints update in between
    observe: list[Mode] = ["observe"] * 5
    steps: list[Mode] = ["step"] * 9
    plan: list[Mode] = [*observe, "handover", *steps, *observe, "handover", *steps]
    tr = h.loop(s, len(plan), x0=x, u0=u, constraints_at={12: same},
                modes=plan.__getitem__)
    _no_verdicts(tr, "observe, shadow_step, handover, step and constraints")
    if np.isnan(tr.shadow).any():
        raise CheckFailed("shadow_step gave no move")
    # in control from its first tick and without a shadow, as a competition's run of a
    # controller alone starts; bounds carries this instance on the same way
    s2 = h.session(fresh=True)
    tr2 = h.loop(s2, 10, x0=x, u0=u, observe_first=0, alone=True)
    _no_verdicts(tr2, "step right after init")
    return ("observe, shadow_step, handover, step, constraints, a second handover, and step "
            "right after init: 40 ticks, every answer finite")


@check("hard", "MV bounds and rate limits held from adversarial states and set-points")
def check_bounds(h: Harness) -> str:
    m = h.model
    lo = np.array([s.lo for s in m.outputs])
    hi = np.array([s.hi for s in m.outputs])
    span = hi - lo
    x_lo, x_hi = m.x_nominal.copy(), m.x_nominal.copy()
    x_lo[h.out] = lo + 0.05 * span
    x_hi[h.out] = hi - 0.05 * span
    r_lo, r_hi = (lo + 0.02 * span).tolist(), (hi - 0.02 * span).tolist()
    cases = [
        ("low state, high set-points, inputs at their minimum", x_lo, h.u_min, r_hi),
        ("high state, low set-points, inputs at their maximum", x_hi, h.u_max, r_lo),
        ("nominal state, inputs at opposite bounds", m.x_nominal,
         np.where(np.arange(m.n_u) % 2 == 0, h.u_max, h.u_min), m.x_nominal[h.out].tolist()),
    ]
    s = h.session()  # one instance, handed the plant afresh in each case
    for what, x0, u0, r in cases:
        tr = h.loop(s, 100, x0=x0.tolist(), u0=u0.tolist(), r=_const(r), alone=ALONE)
        _no_verdicts(tr, what)
        _limits_held(h, tr, what)
    return f"{len(cases)} adversarial cases x 100 samples: every move within bounds and rates"


@check("hard", "deterministic: two fresh instances answer the same inputs the same",
       starts=2)
def check_deterministic(h: Harness) -> str:
    x, u = _steady(h, h.model.d_nominal.tolist())
    r = (h.model.x_nominal[h.out] * 1.02).tolist()
    a = h.session(fresh=True)
    first = h.loop(a, 60, x0=x, u0=u, r=lambda k: r, observe_first=5)
    _no_verdicts(first, "the first instance")
    b = h.session(fresh=True)
    second = h.loop(b, 60, x0=x, u0=u, r=lambda k: r, observe_first=5)
    _no_verdicts(second, "the second instance")
    for name, p, q in (("step", first.raw, second.raw), ("shadow_step", first.shadow,
                                                         second.shadow)):
        differ = ~np.isclose(p, q, rtol=SAME, atol=SAME, equal_nan=True)
        if differ.any():
            k = int(np.nonzero(differ.any(axis=1))[0][0])
            raise CheckFailed(f"two fresh instances given the same inputs answered {name} "
                              f"differently at k = {k}: {_fmt(p[k])} and {_fmt(q[k])}; seed "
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
    x, u = _steady(h, h.model.d_nominal.tolist())
    r = (h.model.x_nominal[h.out] * 1.01).tolist()
    tr = h.loop(s, 400, x0=x, u0=u, r=lambda k: r,
                pauses=lambda i: PAUSE_S if i % PAUSE_EVERY == PAUSE_EVERY // 2 else 0.0)
    _no_verdicts(tr, "400 ticks in closed loop")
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


@check("hard", "bumpless handover from an arbitrary applied input", starts=1)
def check_bumpless(h: Harness) -> str:
    m = h.model
    d = (m.d_nominal + 0.3 * (m.d_max - m.d_nominal)).tolist()
    x, u = _steady(h, d)  # a steady state that the nominal input does not hold
    s = h.session(fresh=True)
    tr = h.loop(s, 80, x0=x, u0=u.tolist(), d=lambda k: d, observe_first=50)
    _no_verdicts(tr, "handover at a steady state")
    _limits_held(h, tr, "handover at a steady state", from_k=50)
    kicks = np.abs(np.diff(np.vstack([u, tr.u[50:70]]), axis=0))
    share = kicks / h.du_max
    if share.max() > KICK_SHARE:
        k, i = np.unravel_index(int(np.argmax(share)), share.shape)
        name = h.spec.inputs[i].name
        raise CheckFailed(f"kick at handover: at a steady state with {name} held at "
                          f"{u[i]:.6g}, move {k} after the handover changes it by "
                          f"{kicks[k, i]:+.6g} ({100 * share[k, i]:.0f} % of its rate limit; "
                          f"allowed {100 * KICK_SHARE:g} %); initialise from obs.u_prev in "
                          f"handover (back-initialisation)")
    # an input nowhere near steady: the first move must still start from it
    odd = np.where(np.arange(m.n_u) % 2 == 0, 0.6 * h.u_max + 0.4 * h.u_min,
                   0.8 * h.u_min + 0.2 * h.u_max)
    tr2 = h.loop(s, 30, u0=odd.tolist(), observe_first=20)  # the same instance, handed back
    _no_verdicts(tr2, "handover from an arbitrary input")
    # the first move: the ones after it are ordinary control, whose limits bounds and
    # unreachable judge (how large they grow here depends on how far the plant drifted)
    _limits_held(h, tr2, "handover from an arbitrary input", from_k=20, to_k=21)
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
    m = h.model
    lo = np.array([s.lo for s in m.outputs])
    hi = np.array([s.hi for s in m.outputs])
    x0 = m.x_nominal.copy()
    x0[h.out] = m.x_nominal[h.out] - 0.1 * (hi - lo)
    r = m.x_nominal[h.out]
    n = round(1.0 / m.dt) if m.time_unit == "h" else 500
    s = h.session(fresh=True)
    tr = h.loop(s, n, x0=x0.tolist(), r=lambda k: r.tolist())
    _no_verdicts(tr, "closed loop from an offset start")
    e0 = r - x0[h.out]
    end = tr.y[-1]
    settle = settling_times(tr.y, end, e0, m.dt)
    names = [o.name for o in m.outputs]
    u = m.time_unit
    where = (f"after {n * m.dt:g} {u} on the plant ({h.mismatch.describe(m)}), from a start "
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
    m = h.model
    if m.n_d == 0:
        raise CheckSkipped("the plant has no disturbance inputs")
    x, u = _steady(h, m.d_nominal.tolist())
    d1 = (m.d_nominal + 0.2 * (m.d_max - m.d_nominal)).tolist()
    n = round(1.0 / m.dt) if m.time_unit == "h" else 500
    s = h.session()
    r = m.x_nominal[h.out]
    tr = h.loop(s, n, x0=x, u0=u.tolist(), r=lambda k: r.tolist(),
                d=lambda k: d1 if k >= 20 else m.d_nominal.tolist())
    _no_verdicts(tr, "the disturbance step")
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
    m = h.model
    if m.n_d == 0:
        raise CheckSkipped("the plant has no disturbance to make a set-point unreachable")
    cases = []
    if m.name == "surge-tank":  # the seed's case: feed density below the density set-point
        cases.append(("feed density 1.3 below the density set-point 1.4", [1.3],
                      m.x_nominal[h.out].tolist()))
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
        tr = h.loop(s, n, r=_const(r), d=_const(d), alone=ALONE)
        _no_verdicts(tr, what)
        _limits_held(h, tr, what)
    return f"{len(cases)} unreachable cases x {n} samples: every move within bounds and rates"


@check("hard", "a constraints update honoured from the next move on", starts=1)
def check_constraints(h: Harness) -> str:
    m = h.model
    x, u = _steady(h, m.d_nominal.tolist())
    span = h.u_max - h.u_min
    new = ConstraintsUpdate(u_min=tuple((u - 0.05 * span).clip(h.u_min).tolist()),
                            u_max=tuple((u + 0.05 * span).clip(max=h.u_max).tolist()),
                            du_max=tuple((h.du_max * 0.2).tolist()))
    lo = np.array([o.lo for o in m.outputs])
    hi = np.array([o.hi for o in m.outputs])
    r_far = (hi - 0.1 * (hi - lo)).tolist()  # wants far more than the new limits allow
    # fresh: the update must find the input still at the steady state, which an instance
    # carried on from another experiment (its estimates off) need not hold for ten samples
    s = h.session(fresh=True)
    tr = h.loop(s, 60, x0=x, u0=u.tolist(), r=lambda k: r_far if k >= 10 else
                m.x_nominal[h.out].tolist(), constraints_at={10: new})
    _no_verdicts(tr, "the constraints update")
    _limits_held(h, tr, "after the constraints update at k = 10",
                 lo=np.asarray(new.u_min), hi=np.asarray(new.u_max),
                 rate=np.asarray(new.du_max), from_k=10,
                 fix="keep every move within the limits of the latest ConstraintsUpdate "
                     "(Controller.constraints), from the next move on")
    return "tightened bounds and rate limits held from the first move after the update"


@check("hard", "the plugin's signature verifies against the trust store")
def check_signature(h: Harness) -> str:
    if h.target.plugin is None:
        raise CheckSkipped("the local PI is site code, not a signed plugin")
    if h.admission is None:
        raise CheckSkipped("no trust store given to check against")
    v = h.admission.check(h.target.plugin)
    if v.status == "unsigned":
        raise CheckSkipped("unsigned (development): the platform runs only signed plugins; "
                           "sign it before you ship (docs/vendor-guide.md)")
    if v.status != "verified":
        raise CheckFailed(f"signature refused: {v.reason}")
    return f"verified: key {v.key_id} of {v.vendor!r}"
