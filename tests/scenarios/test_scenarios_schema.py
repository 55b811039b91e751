"""Scenario files: the embedded case study (seed section 4.5) and validation errors."""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.scenarios import Scenario, ScenarioError, load_scenario, parse_scenario

EXAMPLE = """\
name = "my-scenario"
plant = "surge-tank"
duration_h = 6.0
horizon_h = 0.5
[mismatch]
q_w = 1.1
[disturbances]
rho_i = [[0.0, 1.5], [1.0, 1.6]]
[setpoints]
v = [[0.0, 10.0]]
rho = [[0.0, 1.40], [3.0, 1.45]]
"""

HEAD = 'name = "x"\nduration_h = 6.0\nhorizon_h = 0.5\n'


# -- the default: the seed's case study --------------------------------------------------------

@pytest.fixture(scope="module")
def case() -> Scenario:
    return load_scenario()


def test_default_is_the_seeds_case_study(case):
    assert case.plant == "surge-tank"
    assert case.duration_h == 6.0 and case.horizon_h == 0.5
    assert case.n_samples == 3000
    assert case.horizon_samples == 250
    assert case.input_gains() == (1.0, 1.1)
    assert case.W_e == (1e-3, 1.0)
    assert case.W_u == (0.0, 0.0)


def test_default_feed_density_trace_follows_the_seeds_figure(case):
    d = case.disturbance_samples()
    assert d.shape == (3000, 1)
    rho_i = d[:, 0]
    assert rho_i.max() == pytest.approx(1.74)
    assert rho_i.min() == pytest.approx(1.35)
    t = np.arange(3000) * case.model.dt
    below = np.flatnonzero(rho_i < 1.4)
    assert below[0] == 1300 and below[-1] == 1599       # [2.6, 3.2) h, and only there
    assert len(below) == 300
    assert t[below[0]] == pytest.approx(2.6) and t[below[-1] + 1] == pytest.approx(3.2)
    assert rho_i[0] == 1.5


def test_default_setpoints_are_constant(case):
    r = case.setpoint_samples()
    assert r.shape == (3001, 2)
    np.testing.assert_array_equal(r, np.tile([10.0, 1.4], (3001, 1)))


# -- the example -----------------------------------------------------------------------

def test_example_parses():
    s = parse_scenario(EXAMPLE)
    assert s.name == "my-scenario"
    assert s.n_samples == 3000 and s.horizon_samples == 250
    assert s.input_gains() == (1.0, 1.1)
    assert s.mismatch == {"q_w": 1.1}
    assert s.disturbances["rho_i"] == [(0.0, 1.5), (1.0, 1.6)]


def test_example_samples_change_at_the_change_times():
    s = parse_scenario(EXAMPLE)
    d = s.disturbance_samples()[:, 0]
    assert d[0] == 1.5 and d[499] == 1.5               # t = 0.998 h
    assert d[500] == 1.6 and d[-1] == 1.6              # t = 1.0 h on
    r = s.setpoint_samples()
    assert r.shape == (3001, 2)
    np.testing.assert_array_equal(r[:, 0], 10.0)
    assert r[1499, 1] == 1.40 and r[1500, 1] == 1.45   # t = 3.0 h
    assert r[3000, 1] == 1.45


def test_signals_not_given_stay_nominal():
    s = parse_scenario(HEAD)
    np.testing.assert_array_equal(s.disturbance_samples(), np.full((3000, 1), 1.5))
    np.testing.assert_array_equal(s.setpoint_samples()[-1], [10.0, 1.4])
    assert s.input_gains() == (1.0, 1.0)


def test_load_scenario_from_a_file(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text(EXAMPLE, encoding="utf-8")
    assert load_scenario(p).name == "my-scenario"
    assert load_scenario(str(p)).name == "my-scenario"


# -- errors ------------------------------------------------------------------------------------

def _error(text: str) -> str:
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(text, "bad.toml")
    msg = str(exc.value)
    assert "\n" not in msg, msg
    assert msg.startswith("bad.toml: "), msg
    return msg


@pytest.mark.parametrize(("text", "needles"), [
    (HEAD + "speed = 3\n", ["speed", "unknown key"]),
    (HEAD + "[selector]\nbogus = 1\n", ["selector.bogus", "unknown key"]),
    (HEAD + "[disturbances]\nrho_i = [[0.0, 1.5], [2.0, 1.6], [1.0, 1.5]]\n",
     ["rho_i", "not sorted"]),
    (HEAD + "[disturbances]\nrho_i = [[0.0, 1.5], [1.0, 1.6], [1.0, 1.5]]\n",
     ["rho_i", "not sorted"]),
    (HEAD + "[disturbances]\nrho_i = [[0.0, 2.5]]\n", ["rho_i", "2.5", "bounds"]),
    (HEAD + "[setpoints]\nrho = [[0.0, 1.4], [1.0, 1.6]]\n", ["rho", "1.6", "bounds"]),
    ('name = "x"\nplant = "boiler"\nduration_h = 6.0\nhorizon_h = 0.5\n',
     ["unknown plant", "boiler", "surge-tank"]),
    (HEAD + "[disturbances]\nfoo = [[0.0, 1.5]]\n", ["foo", "no signal"]),
    (HEAD + "[setpoints]\nq_i = [[0.0, 600.0]]\n", ["q_i", "no signal"]),
    (HEAD + "[mismatch]\nq_x = 1.1\n", ["q_x", "no input"]),
    (HEAD + "[mismatch]\nq_w = -1.0\n", ["q_w", "positive"]),
    ('name = "x"\nduration_h = 6.0\nhorizon_h = 0.5001\n', ["horizon_h", "whole number"]),
    ('name = "x"\nduration_h = 6.1\nhorizon_h = 0.5\n', ["duration_h", "whole number"]),
    (HEAD + "[disturbances]\nrho_i = [[0.1, 1.5]]\n", ["rho_i", "start at time 0"]),
    (HEAD + "[disturbances]\nrho_i = []\n", ["rho_i", "empty"]),
    (HEAD + "[selector]\nW_e = [1.0]\n", ["W_e"]),
])
def test_bad_scenarios_raise_one_line_errors(text, needles):
    msg = _error(text)
    for n in needles:
        assert n in msg, (n, msg)


def test_bad_toml():
    msg = _error('name = "x"\nduration_h = \n')
    assert "TOML" in msg


def test_missing_field():
    msg = _error('name = "x"\nhorizon_h = 0.5\n')
    assert "duration_h" in msg


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as exc:
        load_scenario(missing)
    msg = str(exc.value)
    assert "nope.toml" in msg and "no such" in msg and "\n" not in msg


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


CONSTRAINT_BASE = 'name = "c"\nduration_h = 1.0\nhorizon_h = 0.5\n'


@pytest.mark.parametrize(("text", "needle"), [
    ("[[constraints]]\nt_h = 0.5\nu_max = {q_i = 1300.0}\n", "outside the plant's bounds"),
    ("[[constraints]]\nt_h = 0.5\nu_max = {q_x = 100.0}\n", "no input 'q_x'"),
    ("[[constraints]]\nt_h = 0.5\nu_min = {q_i = 800.0}\nu_max = {q_i = 700.0}\n",
     "u_min above its u_max"),
    ("[[constraints]]\nt_h = 0.5\ndu_max = {q_i = 0.0}\n", "greater than 0"),
    ("[[constraints]]\nt_h = 0.6\n[[constraints]]\nt_h = 0.5\n", "sorted in time"),
    ("[[constraints]]\nt_h = 0.5\nrate = {q_i = 1.0}\n", "unknown key"),
])
def test_bad_constraint_changes_are_refused(text: str, needle: str) -> None:
    with pytest.raises(ScenarioError, match=needle):
        parse_scenario(CONSTRAINT_BASE + text, "bad.toml")


def test_constraint_changes_accumulate_in_time() -> None:
    s = parse_scenario(CONSTRAINT_BASE + "[[constraints]]\nt_h = 0.2\nu_max = {q_i = 900.0}\n"
                       "[[constraints]]\nt_h = 0.4\ndu_max = {q_w = 30.0}\n")
    assert s.limits_from(99) is None
    first = s.limits_from(100)
    assert first is not None and first.u_max == (900.0, 750.0) and first.du_max == (100.0, 100.0)
    second = s.limits_from(200)
    assert second is not None and second.u_max == (900.0, 750.0)   # the earlier change stays
    assert second.du_max == (100.0, 30.0)
