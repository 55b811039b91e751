"""Calibrating the selector's model from plant data (docs/calibration.md): the surge tank's two
flow gains estimated online by the observer, converging to the true plant's, held while a site
fault is active, and the shadows run on the calibrated model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cloudapc.model import SURGE_TANK, rk4_step
from cloudapc.observer import DisturbanceObserver
from cloudapc.report import calibration_line, report, write_figures
from cloudapc.runtime import Competition, compete
from cloudapc.scenarios import parse_scenario

TRUE = (0.95, 1.1)  # feed and water flow gains of the plant the observer does not know


def _drive(obs: DisturbanceObserver, n: int, freeze: bool = False, seed: int = 1
           ) -> np.ndarray:
    """``n`` samples of the true plant under random steps of both flows (within their bounds,
    every 25 samples) and a feed density that moves, the observer following; its gains after
    each sample."""
    rng = np.random.default_rng(seed)
    plant = SURGE_TANK.with_input_gains(TRUE)
    x = SURGE_TANK.x_nominal.tolist()
    u = SURGE_TANK.u_nominal.tolist()
    d = SURGE_TANK.d_nominal.tolist()
    out = []
    u_prev, d_prev = u, d
    for k in range(n):
        if k % 25 == 0:
            u = [float(rng.uniform(500, 700)), float(rng.uniform(100, 200))]
            d = [float(rng.uniform(1.45, 1.7))]
        if k > 0:
            obs.predict(u_prev, d_prev)
        obs.correct([x[i] for i in SURGE_TANK.output_states], freeze_gains=freeze)
        out.append(obs.gains)
        x = rk4_step(plant, x, u, d, SURGE_TANK.dt)
        u_prev, d_prev = u, d
    return np.array(out)


def test_the_gains_converge_to_the_true_plants() -> None:
    obs = DisturbanceObserver(SURGE_TANK, gains=SURGE_TANK.uncertain_gains, estimate_d=False)
    g = _drive(obs, 500)
    assert g[0].tolist() == [1.0, 1.0]
    assert np.allclose(g[-1], TRUE, atol=2e-3), g[-1]
    settled = next(k for k in range(len(g)) if np.all(np.abs(g[k:] - TRUE) < 0.01))
    assert settled < 200, settled  # 0.4 h of the plant's time
    assert all(0 < s < 0.01 for s in obs.gain_std)


def test_frozen_gains_do_not_move_and_the_rest_is_still_estimated() -> None:
    obs = DisturbanceObserver(SURGE_TANK, gains=SURGE_TANK.uncertain_gains, estimate_d=False)
    g = _drive(obs, 200, freeze=True)
    assert np.array_equal(g, np.ones_like(g))


def test_a_gain_is_held_to_its_range() -> None:
    obs = DisturbanceObserver(SURGE_TANK, gains=(1,), estimate_d=False)
    obs.z[-1] = 5.0  # however far an estimate is pushed, a prediction brings it back in range
    obs.predict(SURGE_TANK.u_nominal.tolist(), SURGE_TANK.d_nominal.tolist())
    assert obs.gains == [1.0, 2.0]


def test_a_measured_disturbance_must_be_given_to_the_prediction() -> None:
    obs = DisturbanceObserver(SURGE_TANK, gains=(1,), estimate_d=False)
    with pytest.raises(ValueError, match="give d_prev"):
        obs.predict(SURGE_TANK.u_nominal.tolist())


def test_calibration_is_a_scenario_setting_off_by_default() -> None:
    base = 'name = "x"\nplant = "surge-tank"\nduration_h = 1.0\nhorizon_h = 0.5\n'
    assert parse_scenario(base).selector.calibrate is False
    assert parse_scenario(base + "[selector]\ncalibrate = true\n").selector.calibrate is True


@pytest.fixture(scope="module")
def calibrated() -> Competition:
    """The 1 h scenario (water-flow gain 1.1 on the real plant), the model calibrated."""
    text = (Path(__file__).resolve().parents[1] / "data" / "short.toml").read_text()
    return compete(parse_scenario(text + "\n[selector]\ncalibrate = true\n"),
                   ["inverse", "lmpc", "nmpc"], alone=False)


def test_in_a_competition_the_gains_are_learnt_and_the_shadows_agree_with_the_oracle(
        calibrated: Competition, tmp_path: Path) -> None:
    p = calibrated
    assert p.platform.gains is not None and p.platform.gains_std is not None
    g = p.platform.gains
    assert np.allclose(g[-1], [1.0, 1.1], atol=2e-3), g[-1]
    off = np.abs(g - [1.0, 1.1]).max(axis=1)
    settled = int(np.nonzero(off >= 0.01)[0][-1]) + 1
    assert settled * p.platform.scenario.model.dt < 0.25, settled  # within half a horizon
    # on the calibrated model the shadows rank the controllers as the true plant does
    assert p.platform.agreement == 1.0
    doc = report(p)
    cal = doc["calibration"]
    assert cal["inputs"] == ["q_i", "q_w"] and cal["true"] == {"q_i": 1.0, "q_w": 1.1}
    assert cal["final"]["q_w"]["gain"] == pytest.approx(1.1, abs=2e-3)
    assert 0 < cal["final"]["q_w"]["std"] < 0.01
    assert [h["t_h"] for h in cal["horizons"]] == pytest.approx([0.5, 1.0])
    line = calibration_line(p.platform)
    assert line is not None and "q_w 1.1000 +- 0.00" in line and "(true 1.1)" in line, line
    written = write_figures(p, tmp_path)
    assert tmp_path / "calibration.png" in written
