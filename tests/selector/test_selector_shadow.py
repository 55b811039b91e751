"""A controller's shadow loop (``cloudapc.selector.shadow``): the observation it is handed and
one sample of the selector's copy of the plant, the one code the competition loop, the
predictive selection and the conformance kit share."""

from __future__ import annotations

import pytest

from cloudapc.indices import IndexAccumulator
from cloudapc.model import get_plant, output_bounds, rk4_step
from cloudapc.selector import shadow_move, shadow_observation
from cloudapc.site import SafetyLayer

MODEL = get_plant("surge-tank")


def test_the_shadow_observation_is_the_copy_s_outputs_and_the_input_it_applied() -> None:
    x = [11.0, 1.3]
    obs = shadow_observation(7, 7 * MODEL.dt, x, [610.0, 140.0], (10.0, 1.4),
                             list(MODEL.output_states))
    assert (obs.k, obs.t) == (7, pytest.approx(0.014))
    assert obs.y == (11.0, 1.3) and obs.r == (10.0, 1.4) and obs.u_prev == (610.0, 140.0)


def test_a_shadow_move_is_clamped_counted_and_integrated_on_the_nominal_model() -> None:
    safety = SafetyLayer(MODEL.u_min.tolist(), MODEL.u_max.tolist(), MODEL.du_max.tolist())
    acc = IndexAccumulator((1e-3, 1.0), (0.0, 0.0))
    x, u = MODEL.x_nominal.tolist(), MODEL.u_nominal.tolist()
    d = MODEL.d_nominal.tolist()
    r = MODEL.x_nominal.tolist()
    x1, applied, y1 = shadow_move(MODEL, safety, acc, x, u, [u[0] + 500.0, u[1]], d, r,
                                  output_bounds(MODEL))
    assert applied == [u[0] + MODEL.rate_limits[0], u[1]]  # the rate limit held it
    assert acc.violations == 1
    assert x1 == rk4_step(MODEL, x, applied, d, MODEL.dt) and y1 == x1
    held = shadow_move(MODEL, safety, acc, x1, applied, None, d, r, output_bounds(MODEL))
    assert held[1] == applied and acc.violations == 1  # no answer: the input is held
