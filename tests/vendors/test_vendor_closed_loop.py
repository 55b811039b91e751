"""Each reference vendor alone on the mismatched surge tank (seed 4.2 and 4.5).

The plant's water flow is 10 % stronger than the spec says and the feed density steps by
+0.1 t/m3 at t = 0.02 h; every vendor must bring both outputs back to set-point (integral action
for the inverse controller, the input-disturbance observer for the MPCs) while every move stays
in the MV bounds and within 100 m3/h of the input before it.
"""

from __future__ import annotations

import numpy as np

from cloudapc.protocol import Observation

DT = 0.002
SETPOINT = np.array([10.0, 1.4])
#: Settling requirement: by t = 0.3 h both outputs are back, and stay back until 0.4 h.
SETTLED_BY = 0.3
E_RHO, E_V = 1e-3, 0.05


def test_rejects_feed_density_step_offset_free(vendor_cls, make, closed_loop):
    trace = closed_loop(make(vendor_cls), n=200)           # 0.4 h
    e = np.abs(trace.y - SETPOINT)
    # the step really disturbs the loop (otherwise the check below proves nothing)
    assert e[:, 1].max() > 10 * E_RHO
    late = trace.t >= SETTLED_BY - 1e-9
    assert e[late, 1].max() < E_RHO, f"density offset {e[late, 1].max():.2e} t/m3 after 0.3 h"
    assert e[late, 0].max() < E_V, f"level offset {e[late, 0].max():.3f} m3 after 0.3 h"


def test_integral_action_compensates_the_unknown_gain(vendor_cls, make, closed_loop):
    """Steady state on the mismatched plant needs q_w = 250 / 1.1 (not the model's 250) for
    rho_i = 1.6; only a controller with integral action or a disturbance estimate finds it."""
    trace = closed_loop(make(vendor_cls), n=200)
    q_i, q_w = trace.u[-1]
    assert abs(q_w - 250.0 / 1.1) < 0.5
    assert abs(q_i - 500.0) < 0.5


def test_moves_within_bounds_and_rate_limits_under_disturbance(vendor_cls, make, closed_loop,
                                                               within_limits):
    trace = closed_loop(make(vendor_cls), n=200)
    within_limits(trace)


def test_large_setpoint_change_is_rate_limited(vendor_cls, make, closed_loop, within_limits):
    """A set-point far away makes every vendor want more than 100 m3/h at once: the rate limit
    must be active (so the check is not vacuous) and never exceeded."""
    def r(t: float) -> tuple[float, float]:   # the jump comes after the first step, so that it
        return (10.0, 1.4) if t < 0.01 else (16.0, 1.3)   # is not absorbed by back-initialisation

    trace = closed_loop(make(vendor_cls), n=100, r=r, d=lambda t: [1.5])
    within_limits(trace)
    assert np.abs(trace.du).max() > 99.0, "the large step never reached the rate limit"


def _replay(controller, observations: list[Observation], shadow: bool = False) -> list[list[float]]:
    verb = controller.shadow_step if shadow else controller.step
    return [[float(v) for v in verb(obs)] for obs in observations]


def test_two_fresh_instances_give_identical_moves(vendor_cls, make, closed_loop):
    first = make(vendor_cls)
    trace = closed_loop(first, n=120)
    second = make(vendor_cls)
    replayed = _replay(second, trace.observations)
    assert replayed == trace.u[1:].tolist()       # bit for bit, not merely close
    # and the shadow verb of a third instance is just as deterministic
    a, b = make(vendor_cls), make(vendor_cls)
    assert _replay(a, trace.observations, True) == _replay(b, trace.observations, True)


def test_shadow_calls_do_not_touch_the_real_loop(vendor_cls, make, closed_loop):
    """Seed 3.3: the shadow loop has its own observer (or law copy). Interleaving shadow_step
    calls on an unrelated loop must leave the real moves exactly as they were."""
    plain = closed_loop(make(vendor_cls), n=80)
    busy = make(vendor_cls)
    out = []
    for obs in plain.observations:
        busy.shadow_step(Observation(k=obs.k, t=obs.t, y=(12.0, 1.45), r=(10.0, 1.4),
                                     u_prev=(700.0, 50.0)))
        out.append([float(v) for v in busy.step(obs)])
    assert out == plain.u[1:].tolist()


def test_moves_have_the_plant_s_input_count_and_are_finite(vendor_cls, make):
    c = make(vendor_cls)
    obs = Observation(k=0, t=0.0, y=(10.5, 1.41), r=(10.0, 1.4), u_prev=(600.0, 150.0))
    for verb in (c.shadow_step, c.step):
        u = [float(v) for v in verb(obs)]
        assert len(u) == 2 and all(np.isfinite(u))
