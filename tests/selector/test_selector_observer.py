"""The selector's disturbance observer (seed 3.2): it follows the feed density from the
measurements and the inputs, its bias under plant/model mismatch is the one the model predicts,
and the case study selects and scores nearly as with the measured disturbance."""

from __future__ import annotations

import numpy as np

from cloudapc.model import get_plant, rk4_step
from cloudapc.observer import DisturbanceObserver
from cloudapc.runtime import Hosting, close_sessions, open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario
from cloudapc.scenarios.schema import Scenario


def _track(gains: tuple[float, float], u: list[float], d_true: list[float], n: int
           ) -> tuple[DisturbanceObserver, list[float]]:
    model = get_plant("surge-tank")
    plant = model.with_input_gains(gains)
    obs = DisturbanceObserver(model)
    x = model.x_nominal.tolist()
    history = []
    for k in range(n):
        if k:
            obs.predict(u)
        obs.correct(x)
        history.append(obs.d[0])
        x = rk4_step(plant, x, u, [d_true[k]], model.dt)
    return obs, history


def test_it_follows_a_step_of_the_feed_density_within_a_few_samples() -> None:
    u = [600.0, 150.0]  # the nominal input: the level holds, the density follows the feed
    d = [1.5] * 20 + [1.62] * 80
    _, est = _track((1.0, 1.0), u, d, 100)
    assert abs(est[19] - 1.5) < 1e-6
    assert abs(est[26] - 1.62) < 5e-3  # a step shows in rho one sample later
    assert abs(est[-1] - 1.62) < 1e-4


def test_under_mismatch_it_absorbs_the_water_gain_as_the_model_says() -> None:
    """The real plant's water flow is 1.1 times the model's. With the level held, the density's
    equation is matched by d_hat q_i + q_w = d q_i + 1.1 q_w (same rho, same flows), so
    d_hat = d + 0.1 q_w (1 - rho) / q_i."""
    q_w = 150.0
    q_i = 750.0 - 1.1 * q_w  # the real plant's level holds
    rho = (1.5 * q_i + 1.1 * q_w) / (q_i + 1.1 * q_w)  # its density settles here
    _, est = _track((1.0, 1.1), [q_i, q_w], [1.5] * 600, 600)
    assert abs(est[-1] - (1.5 + 0.1 * q_w * (1 - rho) / q_i)) < 1e-4
    assert est[-1] < 1.5  # extra water looks like a thinner feed


def test_the_estimate_stays_within_the_disturbance_bounds() -> None:
    _, est = _track((1.0, 1.0), [300.0, 750.0], [2.0] * 300, 300)  # driven hard: rho falls
    assert all(1.0 <= v <= 2.0 for v in est)


def test_case_study_with_the_disturbance_estimated() -> None:
    base = load_scenario()
    runs = {}
    for measured in (True, False):
        data = base.model_dump()
        data["disturbance_measured"] = measured
        sc = Scenario.model_validate(data)
        sessions = open_sessions(["inverse", "lmpc", "nmpc"], scenario_spec(sc),
                                 Hosting(in_process=True))
        try:
            runs[measured] = run(sc, sessions)
        finally:
            close_sessions(sessions)
    exact, est = runs[True], runs[False]
    assert np.array_equal(exact.d_shadow, exact.d)
    err = est.d_shadow[:, 0] - est.d[:, 0]
    assert np.median(err) < -0.005  # biased by the mismatch, as above
    assert np.sqrt(np.mean(err ** 2)) < 0.03
    # docs/case-study.md: the selection agrees in all but one horizon, the SSE within 1 %
    same = sum(a == b for a, b in zip(exact.selected, est.selected, strict=True))
    assert same >= len(exact.selected) - 1
    assert abs(est.sse_total / exact.sse_total - 1) < 0.01
    assert est.count("site-fault") == 0
